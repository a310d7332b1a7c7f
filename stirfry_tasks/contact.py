"""A broad phase for the spatula-wok contact force on CPU: can the two tools touch at all this step?

Reading one pair's contact force on PhysX's CPU backend means walking the scene's whole contact list in
Python, and with hundreds of particles that list holds thousands of contacts. Both tools are unions of boxes, so an exact
conservative test is cheap: PhysX only creates a contact between two shapes closer than the sum of their
contact offsets, and a box grown by its own contact offset contains every point that close to it. If no
grown wok box overlaps a grown spatula box (separating-axis test, vectorised over the wok's boxes), the
pair has no contact and its force is exactly zero; otherwise the caller walks the contact list as before.
"""

from __future__ import annotations

import numpy as np
import sapien

EPS = 1e-6  # guards the cross-product axes of (nearly) parallel box edges, as in Gottschalk's OBB test
# the nine edge-edge axes A_k x B_l, and the other two indices of each of k and l
K, L = np.divmod(np.arange(9), 3)
K1, K2, L1, L2 = (K + 1) % 3, (K + 2) % 3, (L + 1) % 3, (L + 2) % 3


class BoxSet:
    """A link's box collision shapes in its own frame: centres (n, 3), axes (n, 3, 3) as columns, and
    half sizes (n, 3) grown by each shape's contact offset."""

    def __init__(self, body: sapien.physx.PhysxRigidBodyComponent):
        shapes = body.get_collision_shapes()
        if not all(isinstance(s, sapien.physx.PhysxCollisionShapeBox) for s in shapes):
            raise TypeError(f"{body.name}: the contact broad phase handles box shapes only")
        self.centres = np.array([s.local_pose.p for s in shapes], dtype=np.float64)
        self.axes = np.array([s.local_pose.to_transformation_matrix()[:3, :3] for s in shapes], dtype=np.float64)
        self.half = np.array([np.asarray(s.half_size) + s.contact_offset + EPS for s in shapes], dtype=np.float64)
        self.radius = np.linalg.norm(self.half, axis=1)  # of each grown box's bounding sphere


def boxes_may_touch(a: BoxSet, pose_a: sapien.Pose, b: BoxSet, pose_b: sapien.Pose) -> bool:
    """False only if no box of `a` overlaps any box of `b` (both grown by their contact offsets), so PhysX
    can have generated no contact between the two links."""
    to_a = pose_a.inv() * pose_b
    rot = to_a.to_transformation_matrix()[:3, :3].astype(np.float64)
    b_centres = b.centres @ rot.T + to_a.p
    # bounding spheres first: only the pairs whose spheres meet need the separating-axis test
    near = np.linalg.norm(b_centres[None] - a.centres[:, None], axis=-1) < a.radius[:, None] + b.radius[None]
    ia, ib = np.nonzero(near)
    if len(ia) == 0:
        return False
    return _any_overlap(a.axes[ia], a.half[ia], a.centres[ia], rot @ b.axes[ib], b.half[ib], b_centres[ib])


def _any_overlap(a_axes, a_half, a_centres, b_axes, b_half, b_centres) -> bool:
    """Separating-axis test of box pairs given row by row (Gottschalk, Lin and Manocha's 15 axes)."""
    # r[n, k, l] = A axis k . B axis l; t[n] = the centre offset in A's axes
    r = np.einsum("npk,npl->nkl", a_axes, b_axes)
    abs_r = np.abs(r) + EPS
    t = np.einsum("npk,np->nk", a_axes, b_centres - a_centres)
    separated = (np.abs(t) > a_half + np.einsum("nkl,nl->nk", abs_r, b_half)).any(-1)
    t_b = np.einsum("nk,nkl->nl", t, r)
    separated |= (np.abs(t_b) > np.einsum("nk,nkl->nl", a_half, abs_r) + b_half).any(-1)
    # the nine edge-edge axes A_k x B_l, all at once
    dist = np.abs(t[:, K2] * r[:, K1, L] - t[:, K1] * r[:, K2, L])
    reach = (a_half[:, K1] * abs_r[:, K2, L] + a_half[:, K2] * abs_r[:, K1, L]
             + b_half[:, L1] * abs_r[:, K, L2] + b_half[:, L2] * abs_r[:, K, L1])
    separated |= (dist > reach).any(-1)
    return not bool(separated.all())
