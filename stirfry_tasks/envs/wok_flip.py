from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mani_skill.utils.registration import register_env

from .. import toss
from ..agents import LEFT_REST_QPOS, RIGHT_REST_QPOS, WOK_REST_POSITION
from ..spec import CYCLE_REARM, CYCLE_START
from .wok_scene import POSE_MODES, WokSceneEnv

FLIP_EPISODE_LENGTH = 500   # control steps (10 s): a still start and four tosses of about 2 s each
MAX_TOSSES = 16
TOSSES_TO_SUCCEED = 3       # the episode: at least this many tosses succeed, and nothing is spilled
AIRBORNE_GOAL = 0.3         # a toss succeeds: at least this share of the particles airborne at one instant ...
TURNOVER_GOAL = -0.3        # ... the pile's order along the toss reversed at least this far (Spearman) ...
                            # ... and nothing spilled during it
# The spatula arm, stowed: its rest posture turned away from the wok about the base joint, so that no toss can
# reach it. It holds there through the episode.
SPATULA_STOWED_QPOS = RIGHT_REST_QPOS + np.array([-np.pi / 2, 0, 0, 0, 0, 0, 0])


@register_env("WokFlip-v1", max_episode_steps=FLIP_EPISODE_LENGTH)
class WokFlipEnv(WokSceneEnv):
    """
    **Task Description:**
    Toss the content: the wok throws it up its far wall and out, the pile turns over in the air, and the wok
    catches it (the paper's first simulation experiment, "a single left-arm adaptive wok tossing", sec. IV-A).
    One arm: the left Panda holds the wok; the scene is StirFry-v1's (`WokSceneEnv`: 0.5 kg wok, rim radius
    0.16 m, depth 0.09 m, semi-fluid content, sim 100 Hz, control 50 Hz). The shared scene has the spatula
    arm; here it is stowed, its rest posture turned a quarter turn away about its base joint
    (`SPATULA_STOWED_QPOS`), out of any toss's reach, and held there.

    Actions (default `pd_ee_pose_compliant`, and `pd_ee_pose`): the wok's 6-D tool pose in the world frame
    (x, y, z, roll, pitch, yaw), StirFry-v1's conventions, R = Rz(yaw) Ry(pitch) Rx(roll). `pd_joint_pos`:
    the wok arm's 7 joint targets. The Panda's published limits bind a toss (joint velocity 2.175 / 2.61
    rad/s, joint torque 87 / 12 N m, tool 1.7 m/s and 13 m/s^2; `stirfry_tasks.limits`): the env does not
    enforce them, `benchmarks/flip_limits.py` measures what a toss within them can do.

    **Randomizations:**
    - the content as in StirFry-v1 (type, particle properties, cohesion and viscosity, a jittered pack)

    **Success Conditions:**
    - A toss starts each time the wok moves more than `spec.CYCLE_START` (1.5 cm) from its rest position
      after having come back within `spec.CYCLE_REARM` (0.75 cm) of it; it lasts until the next one starts
      (or the episode ends). A toss succeeds when, during it, at least `AIRBORNE_GOAL` (30 %) of the particles
      were airborne at one instant, the pile's order along the toss direction after it is reversed to a
      Spearman correlation of at most `TURNOVER_GOAL` (-0.3) against its order at the toss's start
      (`stirfry_tasks.toss`), and nothing spilled during it (caught). The toss direction is the horizontal
      direction of the wok's largest excursion from its rest position during the toss (the wok's frame is
      the world's at rest), so a toss may run any way the arm throws fastest.
    - The episode succeeds, at its last step (the suite's rule, `spec.SUCCESS_RULE`), when at least
      `TOSSES_TO_SUCCEED` (3) tosses succeeded and nothing has spilled. `fail` (and `terminated`): a spill.

    `info` adds `airborne_share` (now), `tosses` (started so far), `toss_airborne_peak` and `toss_turnover`
    (the toss in progress, its turnover as of now) and `tosses_succeeded` to the scene's measures;
    `toss_outcomes()` gives each toss's. Episode length `FLIP_EPISODE_LENGTH` (500 control steps, 10 s).
    """

    TASK_ID = "WokFlip-v1"
    ACTION_LAYOUT = "[wok arm] (the spatula arm is stowed)"
    REST_QPOS = (LEFT_REST_QPOS, SPATULA_STOWED_QPOS)
    toss_start = CYCLE_START
    toss_rearm = CYCLE_REARM

    # ------------------------------------------------------------------ configuration
    def _set_flat_action_space(self):
        """The shared scene's bounds for both arms (what `_bounded` clips the full action to), and the wok
        arm's half of them as this task's action space."""
        super()._set_flat_action_space()
        full = self.single_action_space
        half = full.shape[0] // 2
        self.single_action_space = gym.spaces.Box(full.low[:half], full.high[:half], (half,), np.float32)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs) \
            if self.num_envs > 1 else self.single_action_space

    # ------------------------------------------------------------------ episode
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        super()._initialize_episode(env_idx, options)  # the spatula arm starts stowed (REST_QPOS)
        held = self.tool_poses()[:, 6:] if self.control_mode_name in POSE_MODES \
            else torch.as_tensor(SPATULA_STOWED_QPOS, dtype=torch.float32, device=self.device).repeat(self.num_envs, 1)
        if not hasattr(self, "_spatula_hold") or self._spatula_hold.shape[0] != self.num_envs:
            self._spatula_hold = held.clone()
        self._spatula_hold[env_idx] = held[env_idx]

    def _init_task_state(self, env_idx, options):
        n = self.num_envs
        if not hasattr(self, "toss_count") or self.toss_count.shape[0] != n:
            z = lambda dtype=torch.float32: torch.zeros(n, dtype=dtype, device=self.device)  # noqa: E731
            self.toss_count, self.toss_armed = z(torch.int32), z(torch.bool)
            self.airborne_peak, self.toss_spill_start = z(), z(torch.int32)
            self.xy_before = torch.zeros(n, self.num_particles, 2, device=self.device)  # wok frame, at the start
            self.excursion = torch.zeros(n, 2, device=self.device)  # the wok's farthest horizontal offset from rest
            self.in_wok_before = torch.zeros(n, self.num_particles, dtype=torch.bool, device=self.device)
            # per toss: peak airborne share, turnover, particles spilled during it
            self.toss_history = torch.zeros(n, MAX_TOSSES, 3, device=self.device)
            self._airborne_now = z()
        self.toss_count[env_idx] = 0
        self.toss_armed[env_idx] = True
        self.airborne_peak[env_idx] = 0
        self.toss_spill_start[env_idx] = 0
        self.toss_history[env_idx] = 0
        self._airborne_now[env_idx] = 0

    # ------------------------------------------------------------------ stepping
    def _both_arms(self, action: torch.Tensor) -> torch.Tensor:
        """The wok arm's action, and the stowed spatula arm held where it is."""
        return torch.cat([action, self._spatula_hold.to(action.device).expand(action.shape[0], -1)], -1)

    # ------------------------------------------------------------------ task state
    def _track_task(self, state, fresh, step):
        """The tosses: one starts (and the one before it closes) when the wok leaves its rest position by more
        than `toss_start` after having come back within `toss_rearm`; each keeps its airborne peak."""
        r = self.content_params.radius
        local = torch.as_tensor(state["local"], device=self.device)
        world = self.particles.positions().to(self.device)
        in_wok = torch.as_tensor(state["in_wok"], device=self.device)
        air = toss.airborne(world, local, r) & in_wok
        self._airborne_now = torch.where(fresh, air.float().mean(-1), self._airborne_now)
        offset = (torch.as_tensor(state["wok_position"], device=self.device)
                  - torch.as_tensor(WOK_REST_POSITION, dtype=torch.float32, device=self.device))
        away = offset.norm(dim=-1)
        starts = fresh & self.toss_armed & (away > self.toss_start)
        self._xy_now = local[..., :2]
        if starts.any():  # a toss starts, and the one before it closes with its outcome as of now
            closing = starts & (self.toss_count > 0)
            if closing.any():
                self._close_toss(closing, state)
            self.toss_count += starts.to(torch.int32)
            self.xy_before = torch.where(starts[:, None, None], self._xy_now, self.xy_before)
            self.excursion = torch.where(starts[:, None], torch.zeros_like(self.excursion), self.excursion)
            self.in_wok_before = torch.where(starts[:, None], in_wok, self.in_wok_before)
            self.airborne_peak = torch.where(starts, torch.zeros_like(self.airborne_peak), self.airborne_peak)
            self.toss_spill_start = torch.where(starts, self.spilled.sum(-1).to(torch.int32), self.toss_spill_start)
        self.toss_armed = (self.toss_armed & ~starts) | (away < self.toss_rearm)
        in_toss = fresh & (self.toss_count > 0)
        self.airborne_peak = torch.where(in_toss, torch.maximum(self.airborne_peak, self._airborne_now), self.airborne_peak)
        farther = in_toss & (offset[:, :2].norm(dim=-1) > self.excursion.norm(dim=-1))
        self.excursion = torch.where(farther[:, None], offset[:, :2], self.excursion)

    def _current_toss(self, state) -> torch.Tensor:
        """(num_envs, 3) the toss in progress as of now: airborne peak, turnover, particles spilled during it."""
        in_both = self.in_wok_before & torch.as_tensor(state["in_wok"], device=self.device)
        length = self.excursion.norm(dim=-1, keepdim=True)
        direction = torch.where(length > 0, self.excursion / length.clamp_min(1e-9),
                                torch.tensor([1.0, 0.0], device=self.device))
        rho = toss.turnover((self.xy_before * direction[:, None]).sum(-1), (self._xy_now * direction[:, None]).sum(-1),
                            in_both)
        spilled = self.spilled.sum(-1).to(torch.int32) - self.toss_spill_start
        return torch.stack([self.airborne_peak, rho, spilled.float()], -1)

    def _close_toss(self, closing: torch.Tensor, state) -> None:
        outcome = self._current_toss(state)
        slot = (self.toss_count - 1).clamp(0, MAX_TOSSES - 1).long()
        envs = torch.nonzero(closing).flatten()
        self.toss_history[envs, slot[envs]] = outcome[envs]

    def toss_outcomes(self) -> torch.Tensor:
        """(num_envs, tosses, 3) each toss's [airborne peak, turnover, particles spilled during it], the toss in
        progress as of now; tosses up to the most any env made (unmade ones zero)."""
        state = self.content_state()
        history = self.toss_history.clone()
        slot = (self.toss_count - 1).clamp(0, MAX_TOSSES - 1).long()
        started = torch.nonzero(self.toss_count > 0).flatten()
        history[started, slot[started]] = self._current_toss(state)[started]
        return history[:, : int(self.toss_count.max().clamp_max(MAX_TOSSES))]

    @staticmethod
    def toss_succeeded(outcomes: torch.Tensor) -> torch.Tensor:
        """(..., tosses) bool: which tosses of `outcomes` (..., tosses, 3) meet the toss rule."""
        return (outcomes[..., 0] >= AIRBORNE_GOAL) & (outcomes[..., 1] <= TURNOVER_GOAL) & (outcomes[..., 2] == 0)

    def evaluate(self):
        state = self.content_state()
        self._track(state)
        info = self.scene_info(state)
        current = self._current_toss(state)
        cols = torch.arange(MAX_TOSSES, device=self.device)[None]
        done = cols < (self.toss_count - 1).clamp_min(0)[:, None]  # the closed tosses
        succeeded = (self.toss_succeeded(self.toss_history) & done).sum(-1) \
            + (self.toss_succeeded(current) & (self.toss_count > 0))
        spilled = info["spill_count"] > 0
        return dict(
            success=(succeeded >= TOSSES_TO_SUCCEED) & ~spilled,
            fail=spilled,
            airborne_share=self._airborne_now.clone(),
            tosses=self.toss_count.clone(),
            toss_airborne_peak=current[:, 0],
            toss_turnover=torch.where(self.toss_count > 0, current[:, 1], torch.zeros_like(current[:, 1])),
            tosses_succeeded=succeeded.to(torch.int32),
            **info,
        )

    def _get_obs_extra(self, info: dict):
        return dict(tool_poses=info["tool_poses"])

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return (info["airborne_share"] + info["tosses_succeeded"].float() - 0.1 * info["toss_turnover"].clamp_min(0)
                - 5 * info["spill_fraction"] + 2 * info["success"].float())

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return self.compute_dense_reward(obs, action, info) / 6
