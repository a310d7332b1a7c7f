from __future__ import annotations

from numbers import Integral
from typing import Any

import torch

from mani_skill.utils.registration import register_env

from ..agents import WOK_REST_POSITION
from ..spec import CYCLE_REARM, CYCLE_START, DISPLACEMENT_TOLERANCE, EPISODE_LENGTH, SUCCESS_CYCLES, TARGET_DISPLACEMENT
from .wok_scene import WokSceneEnv


@register_env("StirFry-v1", max_episode_steps=EPISODE_LENGTH)
class StirFryEnv(WokSceneEnv):
    """
    **Task Description:**
    Bimanual stir-fry (Liu et al., RA-L 2022). Two Franka Pandas stand on a table 0.58 m apart along the world
    Y axis, both facing +X. The left arm holds a 0.5 kg wok with a green rim, the right arm a spatula; both
    tools replace the gripper. The wok holds semi-fluid content: N sticky rigid particles
    (`stirfry_tasks.content`). The canonical motion is a static phase then cycles of push forward, tilt and
    pull back. The goal is to make the content move like in the demonstrations: every cycle, the content's
    maximum relative displacement delta = |c_content - c_wok| / R_wok (in the wok frame, seen from above) must
    reach the target, without spilling.

    Actions (default `pd_ee_pose_compliant`): 12-D absolute tool poses in the world frame, [left | right] each
    (x, y, z, roll, pitch, yaw), R = Rz(yaw) Ry(pitch) Rx(roll), tracked through ManiSkill's IK + joint PD,
    the spatula arm soft (joint stiffness `spatula_stiffness`, velocity and inertial feed-forward, torques
    capped; `stirfry_tasks.controllers`): it tracks in free space and yields against the wok and the food.
    `pd_ee_pose`: the same actions with a stiff spatula arm. `pd_joint_pos`: 14-D joint targets [left 7 | right 7].
    Sim 100 Hz, control 50 Hz. An action outside the action space is clipped to it (angles wrapped into
    [-pi, pi]) and flagged in `info["action_clipped"]`; a pose the IK cannot reach leaves that arm where it is
    and is flagged in `info["ik_failed"]`.

    **Randomizations:**
    - content type (`content=` "rice" | "vegetables" | "sauce" | "random"), and per content type the particle
      radius, density, friction and drag at each (re)configuration, cohesion and viscosity every episode,
      within the ranges of `stirfry_tasks.content.CONTENT_TYPES`
    - initial particle placement: a jittered pack in the bottom of the wok
    - small joint noise on the initial arm postures (`robot_init_qpos_noise`)
    - optionally the lights' intensity and colour (`lighting_randomization`), for the camera

    **Success Conditions:**
    - the last `success_cycles` completed cycles each had a maximum delta within `displacement_tolerance` of
      `target_displacement` (reset option or constructor argument), and no particle has spilled, at the
      episode's last step (the suite's rule, `spec.SUCCESS_RULE`). `fail` (and `terminated`): a particle spilled.
    A cycle starts each time the wok moves more than `spec.CYCLE_START` (1.5 cm) forward of its rest position,
    after having come back within `spec.CYCLE_REARM` (0.75 cm) of it (`motions.label_stir_fry`, the same rule
    offline). Episode length: `spec.EPISODE_LENGTH` (650 control steps, 13 s).

    **Cooking quality** (in `info`, as of the last cycle start; `cooking_quality()` for now): the evenness of
    the pieces' time on the hot wok, the share heated in the last cycles, the longest unbroken stay of a
    piece on the wok (burn risk), and Lacey's mixing index of the pile's two starting halves.
    """


    TASK_ID = "StirFry-v1"
    cycle_start = CYCLE_START
    cycle_rearm = CYCLE_REARM
    max_cycles = 64
    RECENT_CYCLES = 4

    def __init__(self, *args, target_displacement: float = TARGET_DISPLACEMENT,
                 displacement_tolerance: float = DISPLACEMENT_TOLERANCE, success_cycles: int = SUCCESS_CYCLES, **kwargs):
        checks = (("target_displacement", target_displacement, 0.0 < target_displacement <= 1.0,
                   f"in (0, 1]: a fraction of the rim radius (default {TARGET_DISPLACEMENT})"),
                  ("displacement_tolerance", displacement_tolerance, 0.0 < displacement_tolerance <= 1.0,
                   f"in (0, 1] (default {DISPLACEMENT_TOLERANCE})"),
                  ("success_cycles", success_cycles, isinstance(success_cycles, Integral) and 1 <= success_cycles <= self.max_cycles,
                   f"an integer in 1..{self.max_cycles} (default {SUCCESS_CYCLES})"))
        self.target_displacement = target_displacement
        self.displacement_tolerance = displacement_tolerance
        self.success_cycles = success_cycles
        super().__init__(*args, task_checks=checks, **kwargs)

    # ------------------------------------------------------------------ episode
    def _init_task_state(self, env_idx, options):
        n = self.num_envs
        if not hasattr(self, "cycle_index") or self.cycle_index.shape[0] != n:
            z = lambda dtype=torch.float32: torch.zeros(n, dtype=dtype, device=self.device)  # noqa: E731
            self.cycle_index, self.cycle_armed = z(torch.int32), z(torch.bool)
            self.cycle_max, self.target = z(), z()
            self.cycle_history = torch.zeros(n, self.max_cycles, device=self.device)
            self.cycle_start_step = torch.zeros(n, self.max_cycles, dtype=torch.int32, device=self.device)
        self.cycle_index[env_idx] = 0
        self.cycle_armed[env_idx] = True
        self.cycle_max[env_idx] = 0
        self.cycle_history[env_idx] = 0
        self.cycle_start_step[env_idx] = 0
        self.target[env_idx] = float(options.get("target_displacement", self.target_displacement))
        self._score_completed_cycles()

    # ------------------------------------------------------------------ task state
    def _track_task(self, state, fresh, step):
        """The cycles: one starts (and the one before it closes) when the wok passes `cycle_start` forward of its
        rest after having come back within `cycle_rearm`; each cycle keeps its maximum delta."""
        forward = state["wok_position"][:, 0] - float(WOK_REST_POSITION[0])
        starts = fresh & self.cycle_armed & (forward > self.cycle_start)
        if starts.any():  # a cycle starts (and the one before it closes) a few times per episode
            closing = starts & (self.cycle_index > 0)
            idx = (self.cycle_index - 1).clamp(0, self.max_cycles - 1).long()
            envs = torch.nonzero(closing).flatten()
            self.cycle_history[envs, idx[envs]] = self.cycle_max[envs]
            self.cycle_index += starts.to(torch.int32)
            started = torch.nonzero(starts).flatten()
            self.cycle_start_step[started, (self.cycle_index[started] - 1).clamp(0, self.max_cycles - 1).long()] = step[started]
            self.cycle_max = torch.where(starts, torch.zeros_like(self.cycle_max), self.cycle_max)
            self._score_completed_cycles()
            self._refresh_quality(starts, state)
        self.cycle_armed = (self.cycle_armed & ~starts) | (forward < self.cycle_rearm)
        in_cycle = fresh & (self.cycle_index > 0)
        self.cycle_max = torch.where(in_cycle, torch.maximum(self.cycle_max, state["displacement"]), self.cycle_max)

    def _score_completed_cycles(self):
        """What success reads from the completed cycles, recomputed only when one closes: whether the last
        `success_cycles` of them are within tolerance of the target, and the last one's maximum."""
        completed = (self.cycle_index - 1).clamp_min(0)
        k = self.success_cycles
        cols = torch.arange(self.max_cycles, device=self.device)[None]
        last_k = (cols < completed[:, None]) & (cols >= (completed[:, None] - k))
        err = (self.cycle_history - self.target[:, None]).abs()
        self._completed_cycles = completed
        self._last_cycles_within = torch.where(last_k, err <= self.displacement_tolerance, torch.ones_like(last_k)).all(-1)
        last_max = self.cycle_history.gather(1, (completed - 1).clamp_min(0).long()[:, None])[:, 0]
        self._last_cycle_max = torch.where(completed > 0, last_max, torch.zeros_like(last_max))

    def completed_cycle_maxima(self) -> torch.Tensor:
        """(num_envs, max_cycles) maximum delta of each completed cycle, 0 where none."""
        return self.cycle_history

    def _recent_since(self) -> torch.Tensor:
        """The start of the `RECENT_CYCLES`-th last cycle (the episode start before that many)."""
        k = self.RECENT_CYCLES
        since = self.cycle_start_step.gather(1, (self.cycle_index - k).clamp_min(0).long()[:, None])[:, 0]
        return torch.where(self.cycle_index >= k, since, torch.zeros_like(since))

    def evaluate(self):
        state = self.content_state()
        self._track(state)
        info = self.scene_info(state)
        spilled = info["spill_count"] > 0
        return dict(
            success=(self._completed_cycles >= self.success_cycles) & self._last_cycles_within & ~spilled,
            fail=spilled,
            cycle=self.cycle_index.clone(),
            cycle_max_displacement=self.cycle_max.clone(),
            last_cycle_max_displacement=self._last_cycle_max.clone(),
            target_displacement=self.target.clone(),
            **info,
        )

    def _get_obs_extra(self, info: dict):
        return dict(
            tool_poses=info["tool_poses"],
            content_centroid=info["centroid"],
            displacement=info["displacement"][:, None],
            spill_count=info["spill_count"][:, None].float(),
            cycle_max_displacement=info["cycle_max_displacement"][:, None],
        )

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        started = info["cycle"] > 1
        err = (info["last_cycle_max_displacement"] - info["target_displacement"]).abs()
        shaped = torch.where(started, 1 - torch.tanh(5 * err), torch.zeros_like(err))
        return shaped * (1 - info["spill_fraction"]) + info["success"].float()

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return self.compute_dense_reward(obs, action, info) / 2
