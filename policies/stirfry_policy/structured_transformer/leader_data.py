"""What the policy learns from a stirfry LeRobot dataset besides the follower's weights: the wok demonstrations
the DMP leader is fitted to, the blade's height band, the follower's units in the wok's frame, and the
displacement target of the closed loop."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from stirfry_datasets.check import damaged
from stirfry_datasets.record import read_episodes
from stirfry_tasks.agents import blade_height_above_bowl, to_bowl_frame
from stirfry_tasks.motions import PHASES, phase_progress
from stirfry_tasks.poses import pose_in_frame

from ..feedback import NO_PORTION_TARGET, PortionTarget, cycle_maxima, fit_portion_target
from ..vision import measure
from .features import ACTION, ENV_STATE, FOLLOWER, IMAGE, LEADER, clock_width, labelled_clock

BAND_BINS = 10                  # bins of phase progress (0 -> 1 through each phase) of the blade's height band
# the band: the interquartile range of the demonstrated heights in a bin, the demonstrator's steady press and
# lift; its tails are tremor and the arm's lag (docs/design.md, "Closed loop": 5-95 % left the blade 1-2 mm
# shallow in the stir and low in the tilt)
BAND_PERCENTILES = (25.0, 75.0)


def _chosen_episodes(root: Path, episodes: list[int], train_split_only: bool, demonstrated_only: bool = False) -> list[int]:
    """The train split's episodes when the dataset has one; `demonstrated_only`: only its scale-1 episodes
    (the demonstrations themselves, not the scaled augmentations), when there are any."""
    splits_file = Path(root) / "meta" / "stirfry_episodes.json"
    chosen = sorted(episodes)
    if splits_file.exists():
        meta = json.loads(splits_file.read_text())
        if train_split_only:
            train = set(meta["splits"]["train"])
            chosen = [e for e in chosen if e in train] or chosen
        if demonstrated_only:
            scale = {r["episode_index"]: r["scale"] for r in meta["episodes"]}
            chosen = [e for e in chosen if abs(scale.get(e, 1.0) - 1.0) < 1e-6] or chosen
    return chosen


@dataclass
class Demonstrations:
    """The commanded poses and phase labels of a dataset's episodes (the train split's, when it has one)."""

    actions: list[np.ndarray]  # (T, 12) commanded [wok | spatula] poses, world frame, per episode
    phases: list[np.ndarray]   # (T,) phase labels
    demonstrated: list[bool]   # a scale-1 episode (a demonstration itself, not a scaled augmentation)

    @property
    def wok(self) -> list[np.ndarray]:
        return [a[:, LEADER] for a in self.actions]


def load_demonstrations(root: Path, train_split_only: bool = True) -> Demonstrations:
    """The dataset's commanded poses and phases, read once for all that is learned from them."""
    try:
        episodes = read_episodes(root, (ACTION, "phase"))
    except ValueError as exc:
        raise ValueError(f"{exc}; structured_transformer fits its DMP leader from phase-labelled demonstrations "
                         "(make them with stirfry-data)") from None
    chosen = _chosen_episodes(root, list(episodes), train_split_only)
    demonstrated = set(_chosen_episodes(root, chosen, train_split_only, demonstrated_only=True))
    return Demonstrations([episodes[e][ACTION].astype(np.float64) for e in chosen],
                          [episodes[e]["phase"][:, 0].astype(int) for e in chosen], [e in demonstrated for e in chosen])


@dataclass
class DatasetClock:
    """The leader's clock (features.leader_clock) of every frame of a training dataset, by the frame's `index`:
    what the follower reads beside a training window's wok poses (`phase_input`). A window's frames are
    LeRobot's: the frame's index plus each action delta, clamped to its episode (as lerobot's
    DatasetReader._get_query_indices), so the clock lines up with the batch's action window."""

    clock: np.ndarray  # (N, C) the clock of the frame of dataset index i
    first: np.ndarray  # (N,) the first index of its episode
    last: np.ndarray   # (N,) the last index of its episode

    @classmethod
    def from_dataset(cls, root: Path, phases: int) -> "DatasetClock":
        episodes = read_episodes(root, ("index", "phase"))
        size = 1 + max(int(e["index"].max()) for e in episodes.values())
        clock, first, last = np.zeros((size, clock_width(phases))), np.zeros(size, int), np.zeros(size, int)
        for cols in episodes.values():
            index, phase = cols["index"][:, 0].astype(int), cols["phase"][:, 0].astype(int)
            clock[index] = labelled_clock(phase, phases)
            first[index], last[index] = index.min(), index.max()
        return cls(clock, first, last)

    def windows(self, index: np.ndarray, deltas: list[int]) -> np.ndarray:
        """(B, len(deltas), C) the clock of each window of frames `index` (B,) + `deltas`."""
        index = np.asarray(index, dtype=int).reshape(-1)
        if index.min() < 0 or index.max() >= len(self.clock):
            raise ValueError(f"frame index {int(index.max())} is not in the dataset the policy was built on "
                             f"({len(self.clock)} frames): train on the dataset given to lerobot-train")
        frames = np.clip(index[:, None] + np.asarray(deltas)[None], self.first[index, None], self.last[index, None])
        return self.clock[frames]


def band_bin(progress: np.ndarray) -> np.ndarray:
    """Bin of the blade's height band for a phase progress in (0, 1]."""
    return np.minimum((np.asarray(progress) * BAND_BINS).astype(int), BAND_BINS - 1)


def band_at(band: np.ndarray, phase: int, progress: float, smooth: bool = True) -> np.ndarray:
    """(2,) [m] the bounds (low, high) of the blade's height band (phases, BAND_BINS, 2) at a phase and its progress
    in (0, 1]. `smooth`: interpolated linearly between the centres of the phase's bins and held over its first and
    last half bin, so that a bound does not step where one bin meets the next (a step in the command that the
    compliant arm's feed-forward turns into a strike on the bowl: benchmarks/force_peaks.py); a bin that held no
    demonstrated step (infinite bounds) is not blended. Otherwise the bounds of the progress's own bin."""
    own = band[phase, int(band_bin(progress))]
    if not smooth:
        return own
    x = float(np.clip(progress * BAND_BINS - 0.5, 0.0, BAND_BINS - 1))
    i = min(int(x), BAND_BINS - 2)
    pair = band[phase, i:i + 2]
    if not np.isfinite(pair).all():
        return own
    return pair[0] + (x - i) * (pair[1] - pair[0])


def demonstrated_blade_band(demos: Demonstrations, phases: int = len(PHASES)) -> np.ndarray:
    """(phases, BAND_BINS, 2) [m] (`phases`: how many phase labels the task has, StirFry-v1's four by default): the band of heights at which the demonstrations command the spatula's blade
    above where it first meets the bowl under the commanded wok (`stirfry_tasks.agents.blade_resting_height`;
    negative: pressed into it), per phase and bin of phase progress: the BAND_PERCENTILES of the scale-1
    episodes' heights. Pressed on the bowl while stirring (a, b) and gathering (late d), lifted off where the
    demonstrator turns the food over (late c, early d). (-inf, inf) where a bin holds no step."""
    heights: list[list[float]] = [[] for _ in range(phases * BAND_BINS)]
    for actions, phase, demonstrated in zip(demos.actions, demos.phases, demos.demonstrated):
        if not demonstrated:
            continue
        cells = phase * BAND_BINS + band_bin(phase_progress(phase))
        for cell, wok, spatula in zip(cells, actions[:, LEADER], actions[:, FOLLOWER]):
            heights[cell].append(blade_height_above_bowl(wok, spatula))
    band = [np.percentile(h, BAND_PERCENTILES) if h else (-np.inf, np.inf) for h in heights]
    return np.array(band, dtype=np.float64).reshape(phases, BAND_BINS, 2)


def spatula_in_wok_frame_stats(demos: Demonstrations, bowl: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std), each (6,): the commanded spatula pose in the commanded wok's frame over every step, the
    follower's units when it predicts in the wok's frame (`follower_frame="wok"`); `bowl`: its z the blade's
    height above the bowl (`follower_frame="bowl"`)."""
    local = np.concatenate([pose_in_frame(a[:, LEADER], a[:, FOLLOWER]) for a in demos.actions])
    if bowl:
        local = to_bowl_frame(local)
    return local.mean(0), local.std(0)


class DemonstratedMeasures(NamedTuple):
    """What the closed loop learns from the demonstrations' camera and simulator (`demonstration_measures`)."""

    camera_target: float             # the displacement target, in the camera's units
    simulator_target: float          # the same, in the simulator's privileged delta
    reach: tuple[float, float]       # the camera's highest (front, back) reach over the demonstrated cycles
    portion: PortionTarget           # how the target moves with the camera's portion cue, where it does
    portion_points: tuple[tuple[int, float, float], ...]  # (episode, cue, mean per-cycle maximum) per demonstration


def demonstration_targets(root: Path, repo_id: str, train_split_only: bool = True) -> tuple[float, float]:
    """(camera target, simulator target) of the closed loop (`demonstration_measures`)."""
    measures = demonstration_measures(root, repo_id, train_split_only)
    return measures.camera_target, measures.simulator_target


def demonstration_measures(root: Path, repo_id: str, train_split_only: bool = True) -> DemonstratedMeasures:
    """The closed loop's target and reach envelope, from the demonstrations (the train split's scale-1
    episodes).

    The portion target (feedback.PortionTarget) fits each demonstration's mean per-cycle maximum to its portion
    cue: the median coverage the camera measures over the frames at rest before the first push (cycle 0).

    The reach envelope is the camera's highest reach toward the front and back rims within the demonstrated
    cycles' scoring windows: how far the demonstrations, which spill nothing, let the content go.

    The simulator target is the mean over the demonstrated cycles of the per-cycle maximum of the privileged
    delta (`observation.environment_state` displacement): what the env's success compares with. The camera
    target is the same displacement in the camera's units: the simulator target plus the camera's mean bias
    against the simulator over every demonstrated frame the vision pipeline measured. The camera's own
    per-cycle maxima are not used: at the peak the demonstrated blade, held in front through the pull back,
    hides the front of the content, and those maxima read 0.04-0.06 below the simulator's, while over all
    frames the camera is unbiased within 0.01 (docs/design.md, "Closed loop")."""
    from lerobot.datasets import LeRobotDatasetMetadata
    from lerobot.datasets.video_utils import decode_video_frames

    episodes = read_episodes(root, ("cycle", ENV_STATE, "timestamp"))
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    if IMAGE not in meta.video_keys:
        raise ValueError(f"{root}: no `{IMAGE}` video; the closed loop learns its target from the top camera "
                         "(record with stirfry-data, or set --policy.feedback=false)")
    peaks, bias, reach, points, episode_peaks = [], [], [], [], []
    for e in _chosen_episodes(root, list(episodes), train_split_only, demonstrated_only=True):
        cols = episodes[e]
        cycle = cols["cycle"][:, 0].astype(int)
        ep = meta.episodes[e]
        start = ep[f"videos/{IMAGE}/from_timestamp"]
        video = Path(root) / meta.get_video_file_path(e, IMAGE)
        try:
            frames = decode_video_frames(video, [start + float(t) for t in cols["timestamp"][:, 0]], 0.5 / meta.fps,
                                         return_uint8=True)
        except Exception as exc:  # the decoders raise many types for a damaged or missing file
            raise damaged(video, root, exc) from None
        measured = [measure(f.permute(1, 2, 0).numpy()) for f in frames]
        seen = np.array([np.nan if m is None else m.displacement for m in measured])
        simulated = cols[ENV_STATE][:, 0].astype(np.float64)
        bias += list((seen - simulated)[np.isfinite(seen)])
        maxima = list(cycle_maxima(simulated, cycle).values())
        peaks += maxima
        at_rest = [m.coverage for m, c in zip(measured, cycle) if m is not None and c == 0]
        if maxima and at_rest:
            points.append((e, float(np.median(at_rest)), float(np.mean(maxima))))
            episode_peaks.append(maxima)
        sides = np.array([(np.nan, np.nan) if m is None else (m.reach_front, m.reach_back) for m in measured])
        reach += [cycle_maxima(sides[:, side], cycle) for side in (0, 1)]
    if not peaks or not bias:
        raise ValueError(f"{root}: no complete demonstrated cycle in which the vision pipeline saw the wok")
    simulator = float(np.mean(peaks))
    highest = tuple(max((v for per_cycle in reach[side::2] for v in per_cycle.values()), default=np.inf)
                    for side in (0, 1))
    return DemonstratedMeasures(simulator + float(np.mean(bias)), simulator, highest,
                                fit_portion_target([c for _, c, _ in points], episode_peaks) if points
                                else NO_PORTION_TARGET, tuple(points))
