"""Semi-fluid wok content: N rigid spheres with a batched cohesion/viscosity model.

Each content type samples its particle properties per (re)configuration from documented ranges
(`CONTENT_TYPES`). On top of PhysX contact and friction, pairs of particles whose surfaces are closer than
`cutoff` interact through

* cohesion: an attraction of magnitude `cohesion * m_pair * g * (1 - gap / cutoff)` along the pair axis, so
  `cohesion = 1` holds a pair together against its own weight (sticky rice, sauce);
* viscosity: a damping force `-viscosity * m_pair / (K * dt) * (v_rel . n) n` on the relative normal velocity,
  scaled by the simulation step so that even a fully packed neighbourhood (K = 12) stays explicitly stable;

and each particle gets linear drag and angular damping (rolling resistance: spheres stand in for grains and
dice, which do not roll like marbles). This makes the particles move as a sticky mass rather than as marbles.
Forces are recomputed every physics substep: on CPU from a k-d tree over neighbours (O(N log N), scipy),
on GPU as a dense masked pair computation across all parallel envs (torch).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import torch
from scipy.spatial import cKDTree

from mani_skill.utils.structs.actor import Actor

from .render_meshes import piece_sphere

GRAVITY = 9.81
MAX_NEIGHBOURS = 12


@dataclass(frozen=True)
class ContentType:
    """Ranges (low, high) sampled uniformly per (re)configuration; colours as RGB."""

    radius: tuple[float, float]
    density: tuple[float, float]
    friction: tuple[float, float]
    cohesion: tuple[float, float]
    viscosity: tuple[float, float]
    drag: tuple[float, float]
    rolling: tuple[float, float]  # angular damping: spheres stand in for grains and dice, which do not roll freely
    colours: tuple[tuple[float, float, float], ...]


CONTENT_TYPES: dict[str, ContentType] = {
    # Cooked rice: small, sticky grains clumping together.
    "rice": ContentType(radius=(0.0065, 0.008), density=(700, 900), friction=(0.15, 0.35), cohesion=(0.3, 0.8),
                        viscosity=(0.05, 0.2), drag=(0.2, 0.6), rolling=(2.0, 5.0), colours=((0.96, 0.94, 0.82),)),
    # Diced vegetables in little sauce: bigger, loose, rolling pieces.
    "vegetables": ContentType(radius=(0.008, 0.0095), density=(500, 800), friction=(0.1, 0.3), cohesion=(0.0, 0.2),
                              viscosity=(0.0, 0.1), drag=(0.0, 0.3), rolling=(3.0, 8.0),
                              colours=((0.95, 0.45, 0.05), (0.85, 0.10, 0.10), (0.98, 0.85, 0.15))),
    # Thick sauce: small, slippery, viscous drops that flow as one mass.
    "sauce": ContentType(radius=(0.006, 0.0075), density=(1000, 1200), friction=(0.02, 0.1), cohesion=(0.5, 1.2),
                         viscosity=(0.2, 0.45), drag=(0.5, 1.5), rolling=(0.5, 2.0), colours=((0.70, 0.30, 0.08),)),
}


@dataclass(frozen=True)
class ContentParams:
    kind: str
    radius: float
    density: float
    friction: float
    cohesion: float
    viscosity: float
    drag: float
    rolling: float

    @property
    def mass(self) -> float:
        return self.density * 4.0 / 3.0 * np.pi * self.radius**3

    @property
    def cutoff(self) -> float:
        return 0.5 * self.radius

    @classmethod
    def sample(cls, kind: str, rng: np.random.Generator) -> "ContentParams":
        if kind not in CONTENT_TYPES:
            raise ValueError(f"unknown content type {kind!r}; choose one of {sorted(CONTENT_TYPES)} or 'random'")
        spec = CONTENT_TYPES[kind]
        draw = {f: float(rng.uniform(*getattr(spec, f))) for f in
                ("radius", "density", "friction", "cohesion", "viscosity", "drag", "rolling")}
        return cls(kind=kind, **draw)


class Particles:
    """The content's N spheres in every parallel env, with batched state access and cohesion forces."""

    def __init__(self, scene, params: ContentParams, count: int, rng: np.random.Generator):
        self.scene, self.params, self.count = scene, params, count
        material = sapien.pysapien.physx.PhysxMaterial(params.friction, params.friction, 0.05)
        colours = CONTENT_TYPES[params.kind].colours
        sphere = piece_sphere()  # a low-polygon visual sphere (stirfry_tasks.render_meshes)
        actors = []
        for i in range(count):
            builder = scene.create_actor_builder()
            builder.add_sphere_collision(radius=params.radius, material=material, density=params.density)
            rgb = np.clip(np.array(colours[i % len(colours)]) + rng.normal(0, 0.03, 3), 0, 1)
            look = sapien.render.RenderMaterial(base_color=[*rgb, 1.0], roughness=0.8)
            if sphere is None:
                builder.add_sphere_visual(radius=params.radius, material=look)
            else:
                builder.add_visual_from_file(sphere, scale=[params.radius] * 3, material=look)
            builder.initial_pose = sapien.Pose(p=[0.0, 0.0, 1.0 + 0.03 * i])
            actors.append(builder.build(name=f"particle_{i}"))
        self.actors = actors
        self.view = Actor.merge(actors, name="content")
        self.num_envs = scene.num_envs
        # View order is particle-major: body k belongs to particle k // num_envs, env k % num_envs.
        self._bodies = self.view._bodies
        for body in self._bodies:
            body.set_linear_damping(params.drag)
            body.set_angular_damping(params.rolling)
            body.set_max_linear_velocity(3.0)  # caps tunnelling speed: 3 m/s * 4 ms = 12 mm < 20 mm wall
            body.set_max_depenetration_velocity(0.5)
        self._packed_rows = None if scene.gpu_sim_enabled else self._locate_in_packed_state()

    def _locate_in_packed_state(self) -> np.ndarray | None:
        """Rows of our bodies in PhysX's packed CPU state (one 19 us call instead of 2N Python getters).

        `PhysxCpuSystem.pack()` starts with 13 float32 per rigid dynamic body, in
        `get_rigid_dynamic_components()` order: quaternion (wxyz), position, linear and angular velocity.
        The layout is not documented, so it is checked here and the per-body API is used if it differs.
        """
        px = self.scene.px
        comps = px.get_rigid_dynamic_components()
        rows = np.array([comps.index(b) for b in self._bodies])
        self._packed_len = 13 * len(comps)  # the scene adds no dynamic bodies after the content
        state = np.frombuffer(px.pack(), dtype=np.float32)[: self._packed_len].reshape(-1, 13)[rows]
        expected = np.array([b.entity_pose.p for b in self._bodies], dtype=np.float32)
        return rows if np.allclose(state[:, 4:7], expected, atol=1e-6) else None

    def _cpu_state(self) -> tuple[np.ndarray, np.ndarray]:
        if self._packed_rows is None:
            return (np.array([b.entity_pose.p for b in self._bodies], dtype=np.float32),
                    np.array([b.linear_velocity for b in self._bodies], dtype=np.float32))
        packed = np.frombuffer(self.scene.px.pack(), dtype=np.float32)[: self._packed_len]
        state = packed.reshape(-1, 13)[self._packed_rows]
        return state[:, 4:7], state[:, 7:10]

    def positions(self) -> torch.Tensor:
        """(num_envs, N, 3) world positions."""
        p = self.view.pose.p if self.scene.gpu_sim_enabled else torch.from_numpy(self._cpu_state()[0].copy())
        return p.reshape(self.count, self.num_envs, 3).transpose(0, 1)

    def positions_np(self) -> np.ndarray:
        """(N, 3) float32 world positions of one CPU env (a view of PhysX's packed state, no torch)."""
        return self._cpu_state()[0]

    def velocities(self) -> torch.Tensor:
        v = self.view.linear_velocity if self.scene.gpu_sim_enabled else torch.from_numpy(self._cpu_state()[1].copy())
        return v.reshape(self.count, self.num_envs, 3).transpose(0, 1)

    def set_positions(self, p: torch.Tensor) -> None:
        """p: (num_envs, N, 3). Zeroes velocities."""
        flat = p.transpose(0, 1).reshape(-1, 3)
        if self.scene.gpu_sim_enabled:
            from mani_skill.utils.structs.pose import Pose

            q = torch.zeros(flat.shape[0], 4, device=flat.device)
            q[:, 0] = 1
            self.view.set_pose(Pose.create_from_pq(flat, q))
            self.view.set_linear_velocity(torch.zeros_like(flat))
            self.view.set_angular_velocity(torch.zeros_like(flat))
        else:
            for body, xyz in zip(self._bodies, flat.cpu().numpy()):
                body.entity.set_pose(sapien.Pose(xyz))
                body.set_linear_velocity(np.zeros(3))
                body.set_angular_velocity(np.zeros(3))

    def apply_cohesion(self, cohesion: torch.Tensor, viscosity: torch.Tensor, dt: float) -> None:
        """Add this substep's pair forces. cohesion, viscosity: (num_envs,) per-env coefficients."""
        p = self.params
        reach = 2 * p.radius + p.cutoff
        m_pair = p.mass / 2  # reduced mass of two equal particles
        if self.scene.gpu_sim_enabled:
            self._apply_dense(cohesion, viscosity, dt, reach, m_pair)
            return
        # CPU: one env (ManiSkill's CPU sim holds one sub-scene); sparse neighbour pairs from a k-d tree.
        pos, vel = (x.astype(np.float64) for x in self._cpu_state())
        pairs = cKDTree(pos).query_pairs(reach, output_type="ndarray")
        if len(pairs) == 0:
            return
        i, j = pairs[:, 0], pairs[:, 1]
        d = pos[j] - pos[i]
        dist = np.sqrt(np.einsum("ij,ij->i", d, d)).clip(1e-6)
        n = d / dist[:, None]
        gap = (dist - 2 * p.radius).clip(0.0, p.cutoff)
        attract = float(cohesion[0]) * m_pair * GRAVITY * (1.0 - gap / p.cutoff)
        v_rel_n = np.einsum("ij,ij->i", vel[j] - vel[i], n)
        damp = float(viscosity[0]) * m_pair / (MAX_NEIGHBOURS * dt) * v_rel_n
        f_pair = (attract + damp)[:, None] * n  # force on i, towards j (and opposite on j)
        # per-particle sums, +f on i and -f on j (bincount: one pass per axis, far cheaper than np.add.at)
        ends, signed = np.concatenate([i, j]), np.concatenate([f_pair, -f_pair])
        force = np.stack([np.bincount(ends, signed[:, k], self.count) for k in range(3)], axis=1).astype(np.float32)
        zero = np.zeros(3, dtype=np.float32)
        for body, f in zip(self._bodies, force):
            body.add_force_torque(f, zero)

    def _apply_dense(self, cohesion, viscosity, dt, reach, m_pair):
        p = self.params
        # ManiSkill fetches the GPU state once per control step; the pair forces read this substep's
        self.scene.px.gpu_fetch_rigid_dynamic_data()
        pos, vel = self.positions(), self.velocities()  # (B, N, 3)
        d = pos[:, None, :, :] - pos[:, :, None, :]  # d[b, i, j] = p_j - p_i
        dist = d.norm(dim=-1).clamp_min(1e-6)
        near = (dist < reach) & ~torch.eye(self.count, dtype=torch.bool, device=pos.device)
        n = d / dist[..., None]
        gap = (dist - 2 * p.radius).clamp(0.0, p.cutoff)
        attract = cohesion[:, None, None] * m_pair * GRAVITY * (1.0 - gap / p.cutoff)
        v_rel_n = ((vel[:, None, :, :] - vel[:, :, None, :]) * n).sum(-1)
        damp = viscosity[:, None, None] * m_pair / (MAX_NEIGHBOURS * dt) * v_rel_n
        force = (((attract + damp) * near)[..., None] * n).sum(dim=2)  # (B, N, 3)
        self.view.apply_force(force.transpose(0, 1).reshape(-1, 3))
