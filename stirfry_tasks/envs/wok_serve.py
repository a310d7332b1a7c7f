from __future__ import annotations

from typing import Any

import numpy as np
import sapien
import torch

from mani_skill.utils.registration import register_env

from ..agents import WOK
from ..geometry import PlateGeometry
from .wok_scene import WokSceneEnv

PLATE = PlateGeometry()
# The plate's centre on the table: in front of the wok, under the lip of the wok tilted forward over it. Both arms
# reach it: 0.72 m from either arm's base (a Panda reaches 0.855 m).
PLATE_POSITION = np.array([0.66, 0.0, 0.0])
SERVE_EPISODE_LENGTH = 800   # control steps (16 s): a serve (lift, pour, three scrapes, return: about 7 s), time for a
                             # second serve when the camera sees food left in the wok (6.6 s), and 2 s for the
                             # content to come to rest
SERVED_SHARE = 0.95          # success: at least this share of the particles at rest on the plate ...
SPILL_LIMIT = 0.02           # ... and at most this share anywhere outside the wok and the plate
REST_WINDOW = 25             # control steps (0.5 s) ...
REST_TRAVEL = 0.01           # [m] ... a particle that moved less than this over the last REST_WINDOW steps is at
                             # rest (an instantaneous speed would not do: on a sticky pile a few pieces jitter at
                             # 5-7 cm/s for seconds without going anywhere)


@register_env("WokServe-v1", max_episode_steps=SERVE_EPISODE_LENGTH)
class WokServeEnv(WokSceneEnv):
    """
    **Task Description:**
    Serve the stir-fry onto a plate. The scene is StirFry-v1's (`WokSceneEnv`: the wok arm on the left, the
    spatula arm on the right, 12-D world-frame tool poses, the compliant spatula arm, sim 100 Hz, control 50 Hz)
    with a plate on the table in front of the wok: 24 cm across (`PLATE.radius` 0.12 m), a flat well of 9 cm
    radius and a low flared rim 2 cm high, its centre at `PLATE_POSITION` (0.66, 0, 0) m, 0.72 m from either arm's base: within reach
    of both (a Panda reaches 0.855 m). The episode starts as StirFry-v1's does, the
    content at rest in the wok. A serve: the wok is lifted, carried forward and tilted front edge down over the
    plate, so the content slides out over its lip; the spatula scrapes the bowl toward the lip and pushes out
    what sticks; the wok returns. Rice and sauce cohere (`stirfry_tasks.content`), so part of a portion sticks
    to itself and to the bowl (benchmarks/serve_residue.py measures how much the wok alone leaves).

    **Randomizations:**
    - the content as in StirFry-v1 (type, particle properties, cohesion and viscosity, a jittered pack)
    - the plate's centre: uniform within +-`plate_jitter` (default 1 cm) of `PLATE_POSITION` in x and y

    **Success Conditions:**
    - at the episode's last step (the suite's rule, `spec.SUCCESS_RULE`): at least `SERVED_SHARE` (95 %) of
      the particles lie at rest (moved less than 1 cm in the last 0.5 s) on the plate, and at most `SPILL_LIMIT`
      (2 %) have fallen
      anywhere outside the wok and the plate. `fail` (and `terminated`): more than 2 % spilled.

    `info` adds `plate_share` (particles on the plate), `plate_share_at_rest`, `residue_share` (still in the
    wok's bowl) and `spilled_share` (fallen onto the table or the floor, counted once and for good) to the
    scene's contact force and cooking-quality measures (as of the moment most of the content left the wok).
    Episode length `SERVE_EPISODE_LENGTH` (800 control steps, 16 s: room for a second serve).
    """

    TASK_ID = "WokServe-v1"

    def __init__(self, *args, plate_jitter: float = 0.01, **kwargs):
        checks = (("plate_jitter", plate_jitter, 0.0 <= plate_jitter <= 0.03, "in [0, 0.03] m (default 0.01)"),)
        self.plate_jitter = plate_jitter
        super().__init__(*args, task_checks=checks, **kwargs)

    # ------------------------------------------------------------------ configuration
    def _load_task_scene(self, options: dict):
        builder = self.scene.create_actor_builder()
        material = sapien.pysapien.physx.PhysxMaterial(0.5, 0.5, 0.05)  # glazed ceramic
        for box in PLATE.boxes():
            pose = sapien.Pose(box.xyz, _quat(box.rpy))
            builder.add_box_collision(pose, half_size=[s / 2 for s in box.size], material=material)
            builder.add_box_visual(pose, half_size=[s / 2 for s in box.size],
                                   material=sapien.render.RenderMaterial(base_color=list(box.rgba), roughness=0.3))
        builder.initial_pose = sapien.Pose(PLATE_POSITION)
        self.plate = builder.build_kinematic(name="plate")

    # ------------------------------------------------------------------ episode
    def _init_task_state(self, env_idx, options):
        n = self.num_envs
        if not hasattr(self, "plate_position") or self.plate_position.shape[0] != n:
            self.plate_position = torch.as_tensor(np.tile(PLATE_POSITION, (n, 1)), dtype=torch.float32, device=self.device)
            self.served = torch.zeros(n, dtype=torch.bool, device=self.device)  # most content has left the wok
            # the particles' world positions over the last REST_WINDOW control steps (a ring), and how many kept
            self.position_history = torch.zeros(n, REST_WINDOW, self.num_particles, 3, device=self.device)
            self.history_steps = torch.zeros(n, dtype=torch.long, device=self.device)
        with torch.device(self.device):
            shift = (torch.rand((len(env_idx), 2)) * 2 - 1) * self.plate_jitter
        self.plate_position[env_idx] = torch.as_tensor(PLATE_POSITION, dtype=torch.float32, device=self.device)
        self.plate_position[env_idx, :2] += shift.to(self.device)
        self.plate.set_pose(sapien.Pose(self.plate_position[0].cpu().numpy()) if not self.gpu_sim_enabled
                            else _poses(self.plate_position))
        self.served[env_idx] = False
        self.history_steps[env_idx] = 0

    # ------------------------------------------------------------------ task state
    def serving_state(self, state) -> dict[str, torch.Tensor]:
        """(num_envs, N) where each particle is: on the plate, at rest, in the wok's bowl."""
        r = self.content_params.radius
        world = self.particles.positions().to(self.device)
        on_plate_xy = (world[..., :2] - self.plate_position[:, None, :2]).norm(dim=-1) < PLATE.radius
        height = world[..., 2] - self.plate_position[:, None, 2]
        on_plate = on_plate_xy & (height > -0.005) & (height < PLATE.rim_height + 4 * r)
        # where each particle was REST_WINDOW steps ago (or at the oldest step kept, early in the episode)
        oldest = (self.history_steps - REST_WINDOW).clamp_min(0) % REST_WINDOW
        before = self.position_history[torch.arange(self.num_envs, device=self.device), oldest]
        seen = (self.history_steps > 0)[:, None]
        at_rest = seen & ((world - before).norm(dim=-1) < REST_TRAVEL)
        local = torch.as_tensor(state["local"], device=self.device)
        above_centre = local[..., 2] - WOK.sphere_centre_z
        from_centre = (local[..., :2].square().sum(-1) + above_centre.square()).sqrt()
        in_bowl = (from_centre < WOK.sphere_radius + r) & (local[..., 2] < 3 * r)
        return dict(on_plate=on_plate, at_rest=at_rest, in_bowl=in_bowl, height=height, world=world)

    def _spilled_now(self, state) -> torch.Tensor:
        """Fallen outside the wok and the plate: off the plate and down at the table's height, or below it
        (from the serving state `evaluate()` computed for this step)."""
        s = self._serving
        r = self.content_params.radius
        return ~s["on_plate"] & ~s["in_bowl"] & (s["height"] < PLATE.rim_height + 2 * r)

    def _track_task(self, state, fresh, step):
        slot = self.history_steps % REST_WINDOW
        envs = torch.nonzero(fresh).flatten()
        self.position_history[envs, slot[envs]] = self._serving["world"][envs]
        self.history_steps += fresh.long()
        residue = self._serving["in_bowl"].float().mean(-1)
        newly_served = fresh & ~self.served & (residue < 0.5)
        if newly_served.any():  # the dish's cooking quality: as it was when most of it left the wok
            self._refresh_quality(newly_served, state)
        self.served |= newly_served

    def evaluate(self):
        state = self.content_state()
        self._serving = self.serving_state(state)
        self._track(state)
        info = self.scene_info(state)
        s = self._serving
        n = float(self.num_particles)
        plate_at_rest = (s["on_plate"] & s["at_rest"]).sum(-1) / n
        spilled = self.spilled.sum(-1) / n
        return dict(
            success=(plate_at_rest >= SERVED_SHARE) & (spilled <= SPILL_LIMIT),
            fail=spilled > SPILL_LIMIT,
            plate_share=s["on_plate"].sum(-1) / n,
            plate_share_at_rest=plate_at_rest,
            residue_share=s["in_bowl"].sum(-1) / n,
            spilled_share=spilled,
            plate_position=self.plate_position.clone(),
            **info,
        )

    def _get_obs_extra(self, info: dict):
        return dict(tool_poses=info["tool_poses"], plate_position=info["plate_position"],
                    residue_share=info["residue_share"][:, None], plate_share=info["plate_share"][:, None])

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return info["plate_share_at_rest"] - 5 * info["spilled_share"] - info["residue_share"] + 2 * info["success"].float()

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return self.compute_dense_reward(obs, action, info) / 3


def _quat(rpy) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("xyz", rpy).as_quat(scalar_first=True)


def _poses(positions: torch.Tensor):
    from mani_skill.utils.structs.pose import Pose

    return Pose.create_from_pq(p=positions)
