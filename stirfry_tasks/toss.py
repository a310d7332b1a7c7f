"""What a toss does to the content (WokFlip-v1), as pure functions of particle positions: which particles are
airborne, and how far a toss turned the pile over. Written in torch on (num_envs, N, ...) batches so the
same code serves one CPU env and a GPU batch; the tests build their cases by hand.

- **Airborne**: a particle is airborne when nothing holds it up: it touches neither the wok's inner surface,
  nor the table, nor any particle that is (transitively) held up by them. A sticky clump in flight is
  airborne as a whole although its pieces touch each other; a piece lying on the pile is not.
- **Turnover**: the Spearman rank correlation of the particles' positions along the toss direction (wok
  frame) before a toss and after it landed. A pile that lands where it was reads +1; a pile flipped end
  over end reverses its order along the toss and reads towards -1.
"""

from __future__ import annotations

import torch

from .agents import WOK

# Contact tolerances [m]. The bowl is built of flat facets inside its sphere (stirfry_tasks.geometry): a facet
# lies up to ~3 mm inside the sphere between its corners, so a particle resting on a facet can sit that far
# off the sphere; a particle 4 mm or more off it is off the wall.
WALL_TOLERANCE = 0.004
PAIR_TOLERANCE = 0.001  # two particles touch when their centres are within 2 r plus this
LIP_HEIGHT = 0.01       # [m] above the rim plane, the lip (and a particle on it) still counts as the wok


def on_wok_surface(local: torch.Tensor, radius: float, tolerance: float = WALL_TOLERANCE) -> torch.Tensor:
    """(B, N) particles touching the bowl's inner surface or its lip, from their wok-frame positions (B, N, 3)."""
    radial = local[..., :2].norm(dim=-1)
    above_centre = local[..., 2] - WOK.sphere_centre_z
    from_centre = (radial.square() + above_centre.square()).sqrt()
    within_rim = radial < WOK.rim_radius + WOK.lip_width + radius
    return within_rim & (local[..., 2] < LIP_HEIGHT) & (from_centre >= WOK.sphere_radius - radius - tolerance)


def airborne(world: torch.Tensor, local: torch.Tensor, radius: float, table_height: float = 0.0) -> torch.Tensor:
    """(B, N) bool: the particles that nothing holds up (module docstring), from their world (B, N, 3) and
    wok-frame (B, N, 3) positions. Held up: on the wok's surface, on the table, or touching a particle that is
    held up, through any chain of touching particles."""
    held = on_wok_surface(local, radius) | (world[..., 2] < table_height + radius + WALL_TOLERANCE)
    touching = torch.cdist(world, world) < 2 * radius + PAIR_TOLERANCE  # (B, N, N), the diagonal included
    touching = touching.float()
    for _ in range(world.shape[1]):  # spread "held up" along touching pairs until it stops growing
        grown = held | (torch.bmm(touching, held.float()[..., None])[..., 0] > 0)
        if torch.equal(grown, held):
            break
        held = grown
    return ~held


def ranks(x: torch.Tensor) -> torch.Tensor:
    """(B, N) the rank of each value along the last axis (0-based; continuous positions have no ties)."""
    return x.argsort(dim=-1).argsort(dim=-1).float()


def turnover(before: torch.Tensor, after: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """(B,) Spearman's rank correlation of `before` and `after` (B, N) over the particles in `mask` (B, N):
    +1 the same order, -1 the reverse. Fewer than 3 particles in the mask read 0."""
    if mask is None:
        mask = torch.ones_like(before, dtype=torch.bool)
    big = torch.finfo(before.dtype).max
    out = torch.zeros(before.shape[0], device=before.device)
    for i in range(before.shape[0]):  # the mask differs per env; ranks are taken over the masked particles only
        m = mask[i]
        if int(m.sum()) < 3:
            continue
        a, b = ranks(before[i][m][None])[0], ranks(after[i][m][None])[0]
        a, b = a - a.mean(), b - b.mean()
        out[i] = (a * b).sum() / (a.norm() * b.norm()).clamp_min(1 / big)
    return out
