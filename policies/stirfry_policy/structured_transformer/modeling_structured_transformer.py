"""The decoupled stir-fry policy as a LeRobot policy: a DMP leader for the wok, the Structured-Transformer
follower for the spatula, and the closed loop that adjusts the leader from the top camera. One policy type for
the suite's tasks: its `task` (learned from the training dataset) picks the leader and the loop.

Where the parts live: the network in `network.py`, its step-by-step inference in `inference.py`, one env's
closed loop in `closed_loop.py`, what is learned from a dataset besides the follower in `leader_data.py`.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from lerobot.policies.pretrained import PreTrainedPolicy

from stirfry_tasks.agents import blade_height_clipped
from stirfry_tasks.motions import TASK_PHASES
from stirfry_tasks.agents import from_bowl_frame, to_bowl_frame
from stirfry_tasks.poses import pose_from_frame, pose_in_frame
from stirfry_tasks.spec import DEFAULT_TASK

from ..dmp import ServeLeader, StirFryLeader
from ..feedback import NO_PORTION_TARGET, PortionTarget
from ..normalise import PoseNormaliser
from .closed_loop import FeedbackRound, LeaderLoop, ResidueCheck, ServeLoop, leader_loop
from .configuration_structured_transformer import StructuredTransformerConfig
from .features import ACTION, FOLLOWER, IMAGE, LEADER, POSE_DIM, POSES, STATE, labelled_clock, leader_clock
from .inference import IncrementalFollower
from .leader_data import BAND_BINS, DatasetClock, band_at
from .network import StructuredTransformer, follower_loss


LEADERS = {"StirFry-v1": StirFryLeader, "WokServe-v1": ServeLeader}  # the leader of each task the policy runs


class DisplacementTarget(NamedTuple):
    """The closed loop's target, learned from the demonstrations: the mean per-cycle maximum displacement."""

    camera: float     # as the top camera measures it (what the loop compares with)
    simulator: float  # the simulator's privileged delta of the same cycles (the env's success threshold)


class StructuredTransformerPolicy(PreTrainedPolicy):
    """`select_action` returns [leader from the DMP plan | follower from the Structured-Transformer, kept within
    the demonstrated band of blade heights (`blade_band`) and raised by `spatula_clearance`], normalised
    (LeRobot's post-processor unnormalises). The follower reads and predicts the spatula in the wok's frame
    (`follower_frame`; `follower_units` and `spatula_pose` map it, written once). The leader, the displacement
    target, the blade's height band and the follower's units in the wok's frame are learned from the training
    data when the policy is built with `dataset_meta` (lerobot-train: `learn_from_dataset`) and kept in buffers,
    so `from_pretrained` restores them exactly. The task (`config.task`, the training dataset's) sets the
    leader (`LEADERS`) and the loop (`closed_loop.leader_loop`); datasets and envs of another task are refused.

    During an episode: `closed_loops` holds each env's loop (`LeaderLoop`, or `ServeLoop` in WokServe-v1), and
    `feedback_rounds(i)` env i's feedback rounds (or residue checks) so far."""

    config_class = StructuredTransformerConfig
    name = "structured_transformer"

    LEADER_BUFFERS = ("weights", "y0", "goal", "meta", "points")  # StirFryLeader.to_arrays, as dmp_<key>

    def __init__(self, config: StructuredTransformerConfig, dataset_stats: dict | None = None,
                 dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        root = getattr(dataset_meta, "root", None) if dataset_meta is not None else None
        if root is not None:
            self._take_dataset_task(Path(root))
        config.phase_input = config.reads_leader_clock  # the task's default, fixed in the saved config
        self.model = StructuredTransformer(config)
        self._dataset_clock: DatasetClock | None = None  # the training frames' leader clock (phase_input)
        self._leader: StirFryLeader | ServeLeader | None = None  # built from the buffers on first use
        n, dmps = config.dmp_basis, len(self.leader_class.PHASES)
        for name, shape in dict(dmp_weights=(dmps, POSE_DIM, n), dmp_y0=(dmps, POSE_DIM), dmp_goal=(dmps, POSE_DIM),
                                dmp_meta=(len(self.leader_class.META_FIELDS),), dmp_points=(dmps + 1, POSE_DIM),
                                action_mean=(POSES,), action_std=(POSES,), state_mean=(POSES,), state_std=(POSES,),
                                leader_fitted=(1,), displacement_target=(len(DisplacementTarget._fields),),
                                wok_frame_mean=(POSE_DIM,), wok_frame_std=(POSE_DIM,)).items():
            self.register_buffer(name, torch.zeros(shape, dtype=torch.float64))
        # [m] (low, high) per phase and bin of phase progress; (-inf, inf) until learned (`set_blade_band`)
        band = torch.tensor([-torch.inf, torch.inf], dtype=torch.float64).repeat(len(TASK_PHASES[self.task]), BAND_BINS, 1)
        self.register_buffer("blade_band", band)
        # (front, back) the demonstrations' highest camera reach toward either rim; inf until learned
        self.register_buffer("demonstrated_reach", torch.full((2,), torch.inf, dtype=torch.float64))
        # feedback.PortionTarget as an array; a checkpoint from before keeps this: no portion dependence
        self.register_buffer("portion_target_fit", torch.as_tensor(NO_PORTION_TARGET.to_array()))
        for key, prefix in ((ACTION, "action"), (STATE, "state")):
            if dataset_stats is not None and key in dataset_stats:
                for stat in ("mean", "std"):
                    getattr(self, f"{prefix}_{stat}").copy_(torch.as_tensor(np.asarray(dataset_stats[key][stat]),
                                                                            dtype=torch.float64))
        if root is not None:
            self.learn_from_dataset(Path(root), dataset_meta.fps, dataset_meta.repo_id)
        self.reset()

    @property
    def task(self) -> str:
        """The suite's task the policy is for."""
        return self.config.suite_task

    @property
    def leader_class(self) -> type[StirFryLeader] | type[ServeLeader]:
        if self.task not in LEADERS:
            raise ValueError(f"structured_transformer has no leader for task {self.task!r}; it runs {', '.join(LEADERS)}")
        return LEADERS[self.task]

    def _take_dataset_task(self, root: Path) -> None:
        """config.task from the training dataset (None: the dataset's); a config naming another task is refused."""
        from stirfry_datasets.record import dataset_task

        found = dataset_task(root) or DEFAULT_TASK
        if self.config.task is not None and self.config.task != found:
            raise ValueError(f"--policy.task={self.config.task}, but {root} holds {found} demonstrations: train on a "
                             f"{self.config.task} dataset (stirfry-data generate --task {self.config.task}) or leave "
                             "--policy.task unset (the dataset's)")
        self.config.task = found

    # ---- what is learned from the dataset besides the follower
    def learn_from_dataset(self, root: Path, fps: int, repo_id: str) -> None:
        """Fit the task's DMP leader to the demonstrations' wok poses, learn the blade's height band and the
        spatula's units in the wok's frame from their commanded poses and (StirFry-v1, with feedback) the
        displacement target from their top-camera video and simulator state. lerobot-train gets here through
        `dataset_meta`."""
        from stirfry_datasets.record import require_task

        from .leader_data import (demonstrated_blade_band, demonstration_measures, load_demonstrations,
                                  spatula_in_wok_frame_stats)

        require_task(root, self.task, f"this structured_transformer (a {self.task} policy)")
        demos = load_demonstrations(root, self.config.train_split_only)
        self.set_leader(self.leader_class.fit(demos.wok, demos.phases, 1.0 / fps, self.config.dmp_basis))
        self.set_blade_band(demonstrated_blade_band(demos, len(TASK_PHASES[self.task])))
        self.set_wok_frame_stats(*spatula_in_wok_frame_stats(demos, bowl=self.config.follower_frame == "bowl"))
        if self.config.phase_input:
            self._dataset_clock = DatasetClock.from_dataset(root, len(TASK_PHASES[self.task]))
        if self.config.feedback and leader_loop(self.task) is LeaderLoop:  # the displacement loop has a target; the serve loop none
            measures = demonstration_measures(root, repo_id, self.config.train_split_only)
            self.set_target(measures.camera_target, measures.simulator_target)
            self.set_reach_limit(*measures.reach)
            self.set_portion_target(measures.portion)

    def set_blade_band(self, band: np.ndarray) -> None:
        """(phases, BAND_BINS, 2) [m] the lowest and highest the commanded blade may sit above its first contact
        with the bowl, per phase and bin of phase progress."""
        self.blade_band.copy_(torch.as_tensor(np.asarray(band), dtype=torch.float64))

    def set_wok_frame_stats(self, mean: np.ndarray, std: np.ndarray) -> None:
        """(6,) mean and std of the spatula pose in the wok's frame (`follower_frame="bowl"`: its z the blade's height
        above the bowl): the follower's units."""
        self.wok_frame_mean.copy_(torch.as_tensor(np.asarray(mean), dtype=torch.float64))
        self.wok_frame_std.copy_(torch.as_tensor(np.asarray(std), dtype=torch.float64))

    def set_target(self, camera: float, simulator: float) -> None:
        """The closed loop's target (camera measure) and the same demonstrations' privileged delta."""
        self.displacement_target.copy_(torch.tensor([camera, simulator], dtype=torch.float64))

    def set_reach_limit(self, front: float, back: float) -> None:
        """The demonstrations' highest camera reach toward the front and back rims (the reach guard's envelope)."""
        self.demonstrated_reach.copy_(torch.tensor([front, back], dtype=torch.float64))

    def set_portion_target(self, portion: PortionTarget) -> None:
        """How the closed loop's target moves with the camera's portion cue (feedback.fit_portion_target)."""
        self.portion_target_fit.copy_(torch.as_tensor(portion.to_array()))

    @property
    def portion_target(self) -> PortionTarget:
        return PortionTarget.from_array(self.portion_target_fit.cpu().numpy())

    @property
    def reach_limit(self) -> tuple[float, float] | None:
        """(front, back) the reach guard's envelope, or None where it was not learned (a checkpoint from before)."""
        front, back = (float(x) for x in self.demonstrated_reach)
        return (front, back) if np.isfinite([front, back]).all() else None

    @property
    def target(self) -> DisplacementTarget:
        return DisplacementTarget(*(float(x) for x in self.displacement_target))

    def set_leader(self, leader: StirFryLeader | ServeLeader) -> None:
        if not isinstance(leader, self.leader_class):
            raise TypeError(f"a {self.task} policy's leader is a {self.leader_class.__name__}, not {type(leader).__name__}")
        arrays = leader.to_arrays()
        for key in self.LEADER_BUFFERS:
            getattr(self, f"dmp_{key}").copy_(torch.as_tensor(arrays[key], dtype=torch.float64))
        self.leader_fitted.fill_(1.0)
        self._leader = None

    @property
    def leader(self) -> StirFryLeader | ServeLeader:
        if self.leader_fitted.item() != 1.0:
            raise RuntimeError("this structured_transformer has no fitted leader: train it with lerobot-train on a "
                               "stirfry dataset (with the `phase` feature), or call set_leader()")
        if self._leader is None:
            self._leader = self.leader_class.from_arrays({k: getattr(self, f"dmp_{k}").cpu().numpy()
                                                          for k in self.LEADER_BUFFERS})
        return self._leader

    @property
    def action_normaliser(self) -> PoseNormaliser:
        """World poses <-> the follower's units, with the dataset's action statistics."""
        return PoseNormaliser.from_stats(self.action_mean, self.action_std)

    @property
    def state_normaliser(self) -> PoseNormaliser:
        """`observation.state` as the pre-processor normalised it <-> world poses."""
        return PoseNormaliser.from_stats(self.state_mean, self.state_std)

    @property
    def follower_normaliser(self) -> PoseNormaliser:
        """The spatula pose in the follower's frame (`follower_frame`) <-> the network's units (6-D)."""
        if self.config.follower_frame == "world":
            return PoseNormaliser.from_stats(self.action_mean[FOLLOWER], self.action_std[FOLLOWER])
        if not bool((self.wok_frame_std > 0).all()):
            raise RuntimeError("this structured_transformer predicts the spatula in the wok's frame but has not learned "
                               "that frame's units: train it with lerobot-train on a stirfry dataset, call "
                               "set_wok_frame_stats(), or set follower_frame='world' (a checkpoint saved before "
                               "follower_frame existed predicts in the world frame: set \"follower_frame\": \"world\" "
                               "in its config.json)")
        return PoseNormaliser.from_stats(self.wok_frame_mean, self.wok_frame_std)

    def follower_units(self, wok: Tensor, spatula: Tensor) -> Tensor:
        """(..., 6) world wok and spatula poses (float64) -> the spatula in the follower network's units."""
        frame = self.config.follower_frame
        local = spatula if frame == "world" else pose_in_frame(wok, spatula)
        return self.follower_normaliser.normalise(to_bowl_frame(local) if frame == "bowl" else local, slice(None))

    def spatula_pose(self, wok: Tensor, follower: Tensor) -> Tensor:
        """The inverse of `follower_units`: the network's output under (..., 6) world wok poses (float64) -> world
        spatula poses."""
        frame = self.config.follower_frame
        local = self.follower_normaliser.unnormalise(follower.to(wok.dtype), slice(None))
        if frame == "bowl":
            local = from_bowl_frame(local)
        return local if frame == "world" else pose_from_frame(wok, local)

    # ---- LeRobot API
    def get_optim_params(self):
        return self.model.parameters()

    def reset(self):
        self.closed_loops: list[LeaderLoop | ServeLoop] | None = None  # one per env of the batch, made at the first step
        self._t, self._follower = 0, None
        self.blade_band_moves: list[np.ndarray] = []  # per step, (B,) [m]: how far the band moved each env's blade


    def feedback_rounds(self, env: int = 0) -> list[FeedbackRound] | list[ResidueCheck]:
        """Env `env`'s feedback rounds (WokServe-v1: residue checks) in the current episode (empty before the first
        step and open loop)."""
        return [] if self.closed_loops is None else self.closed_loops[env].rounds

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        actions = batch[ACTION]  # (B, context + 1, 12), normalised; index 0 is a_{t-1}
        if actions.ndim != 3 or actions.shape[-1] != POSES:
            raise ValueError(f"expected action windows (B, {self.config.context + 1}, {POSES}), got {tuple(actions.shape)}")
        cfg = self.config
        world = self.action_normaliser.unnormalise(actions.to(torch.float64), slice(None))
        follower = self.follower_units(world[..., LEADER], world[..., FOLLOWER]).to(actions.dtype)
        left = actions[:, 1:, LEADER]
        if cfg.phase_input:
            if self._dataset_clock is None or "index" not in batch:
                raise RuntimeError("this structured_transformer reads the leader's clock (phase_input), which training "
                                   "takes from the dataset's phase labels by each frame's `index`: build it with "
                                   "lerobot-train on a stirfry dataset (dataset_meta), or set --policy.phase_input=false")
            clock = self._dataset_clock.windows(batch["index"].cpu().numpy(), cfg.action_delta_indices)[:, 1:]
            left = torch.cat([left, torch.as_tensor(clock, dtype=left.dtype, device=left.device)], -1)
        return follower_loss(self.model, left, follower[:, 1:], follower[:, 0],
                             cfg.soft_dtw_gamma, cfg.mse_weight, cfg.teacher_noise)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor]) -> Tensor:
        return self.select_action(batch)[:, None]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor]) -> Tensor:
        self.eval()
        state = batch[STATE]
        if self.closed_loops is None:
            from stirfry_datasets.record import task_of_string

            other = [t for t in batch.get("task") or [] if task_of_string(t) != self.task]
            if other:  # the env's language task (stirfry_datasets.record.task_string) is of another task
                raise ValueError(f"this structured_transformer is a {self.task} policy, but the env asks to {other[0]!r}: "
                                 f"evaluate it with --env.task={self.task}")
            self._start_episode(state)
        if self.config.feedback:
            if IMAGE not in batch:
                raise ValueError(f"the closed loop measures `{IMAGE}`, which this batch lacks; give the env's top "
                                 "camera, or run open loop with --policy.feedback=false")
            frames = (batch[IMAGE].permute(0, 2, 3, 1) * 255).round().clamp(0, 255).to(torch.uint8).cpu().numpy()
            if any([loop.observe(self._t, frame) for loop, frame in zip(self.closed_loops, frames)]):  # every loop observes
                self._follower.replanned()
        leader = self.planned_leader(self._t, self._t + 1)[:, 0]
        wok = self.action_normaliser.unnormalise(leader.to(torch.float64), LEADER)
        spatula = self.commanded_spatula(wok, self.spatula_pose(wok, self._follower.step(leader)), self._t)
        spatula[:, 2] += self.config.spatula_clearance  # world z; the follower's own history is not lifted
        self._t += 1
        follower = self.action_normaliser.normalise(spatula, FOLLOWER)
        return torch.cat([leader, follower.to(leader.dtype)], -1).to(state.dtype)

    def commanded_spatula(self, wok: Tensor, spatula: Tensor, t: int) -> Tensor:
        """(B, 6) world spatula poses of step t of the episode, each moved into the blade's height band of its env's
        planned phase and progress at t, under the (B, 6) world wok poses of the step (a new tensor)."""
        if not self.config.blade_band:
            return spatula.clone()
        band = self.blade_band.cpu().numpy()
        kept, moves = [], []
        for loop, w, s in zip(self.closed_loops, wok.cpu().numpy(), spatula.cpu().numpy()):
            phase, progress = loop.phase_at(t)
            low, high = band_at(band, phase, progress, self.config.blade_band_smooth)
            pose, move = blade_height_clipped(w, s, low, high if self.config.blade_band_lowers else np.inf)
            kept.append(pose)
            moves.append(move)
        self.blade_band_moves.append(np.asarray(moves))
        return torch.as_tensor(np.stack(kept), dtype=spatula.dtype, device=spatula.device)

    def _start_episode(self, state: Tensor) -> None:
        """At an episode's first step: each env's leader loop starts from its observed wok pose, the follower
        from the observed spatula pose."""
        observed = self.state_normaliser.unnormalise(state.to(torch.float64), slice(None))
        target, loop = self.target.camera, leader_loop(self.task)
        guard = (dict(reach_limit=self.reach_limit, portion=self.portion_target if self.config.portion_target else None)
                 if loop is LeaderLoop else {})  # the displacement loop's
        self.closed_loops = [loop(self.leader, self.config, target, o[LEADER].cpu().numpy(), **guard) for o in observed]
        dtype = self.model.head.weight.dtype
        self._follower = IncrementalFollower(self.model, plan=self.follower_plan, keep=self.config.window_keep_steps)
        self._follower.reset(self.follower_units(observed[:, LEADER], observed[:, FOLLOWER]).to(dtype))

    def planned_leader(self, first: int, end: int) -> Tensor:
        """(B, end - first, 6) the leaders' planned wok poses of those steps, normalised as the follower reads them."""
        poses = np.stack([[loop.pose(t) for t in range(first, end)] for loop in self.closed_loops])
        leader = self.action_normaliser.normalise(torch.as_tensor(poses, device=self.action_mean.device), LEADER)
        return leader.to(self.model.head.weight.dtype)

    def follower_plan(self, first: int, end: int) -> Tensor:
        """(B, end - first, left_width) what the follower reads of those steps: the planned wok poses
        (`planned_leader`) and, with `phase_input`, the leader's clock of its plan."""
        leader = self.planned_leader(first, end)
        if not self.config.phase_input:
            return leader
        phases = len(TASK_PHASES[self.task])
        clock = np.stack([[leader_clock(*loop.phase_at(t), phases) for t in range(first, end)] for loop in self.closed_loops])
        return torch.cat([leader, torch.as_tensor(clock, dtype=leader.dtype, device=leader.device)], -1)

    def rollout_follower(self, left_poses: np.ndarray, right_init: np.ndarray, phase: np.ndarray | None = None) -> np.ndarray:
        """World-frame API: (T, 6) wok poses and the spatula pose before t=0 -> (T, 6) generated spatula poses.
        `phase` (T,): the wok motion's phase labels, which a follower with `phase_input` reads as its clock."""
        device, dtype = self.action_mean.device, self.model.head.weight.dtype
        wok = torch.as_tensor(np.asarray(left_poses), dtype=torch.float64, device=device)
        spatula0 = torch.as_tensor(np.asarray(right_init), dtype=torch.float64, device=device)
        left = self.action_normaliser.normalise(wok, LEADER)
        if self.config.phase_input:
            if phase is None or len(phase) != len(wok):
                raise ValueError(f"this follower reads the leader's clock (phase_input): pass the {len(wok)} phase labels "
                                 "of the wok motion")
            clock = labelled_clock(phase, len(TASK_PHASES[self.task]))
            left = torch.cat([left, torch.as_tensor(clock, dtype=left.dtype, device=device)], -1)
        self.eval()
        out = self.model.rollout(left[None].to(dtype), self.follower_units(wok[0], spatula0)[None].to(dtype))
        return self.spatula_pose(wok, out[0]).cpu().numpy()
