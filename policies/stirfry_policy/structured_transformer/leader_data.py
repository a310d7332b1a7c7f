"""What the policy learns from a stirfry LeRobot dataset besides the follower: the wok demonstrations the DMP
leader is fitted to, and the displacement target of the closed loop."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from stirfry_datasets.record import read_episodes
from stirfry_tasks.agents import blade_height_above_bowl
from stirfry_tasks.motions import PHASES, phase_progress

from ..feedback import cycle_maxima
from ..vision import measure
from .features import ACTION, ENV_STATE, FOLLOWER, IMAGE, LEADER

BAND_BINS = 10                  # bins of phase progress (0 -> 1 through each phase) of the blade's height band
BAND_PERCENTILES = (5.0, 95.0)  # the band: these percentiles of the demonstrated heights in a bin (not the
                                # extremes, which tremor and the arm's lag set)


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


def load_wok_demonstrations(root: Path, train_split_only: bool = True) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """([(T, 6) commanded wok poses], [(T,) phases]) per episode (the train split's, when the dataset has one)."""
    try:
        episodes = read_episodes(root, (ACTION, "phase"))
    except ValueError as exc:
        raise ValueError(f"{exc}; structured_transformer fits its DMP leader from phase-labelled demonstrations "
                         "(make them with stirfry-data)") from None
    chosen = _chosen_episodes(root, list(episodes), train_split_only)
    return ([episodes[e][ACTION][:, LEADER].astype(np.float64) for e in chosen],
            [episodes[e]["phase"][:, 0].astype(int) for e in chosen])


def band_bin(progress: np.ndarray) -> np.ndarray:
    """Bin of the blade's height band for a phase progress in (0, 1]."""
    return np.minimum((np.asarray(progress) * BAND_BINS).astype(int), BAND_BINS - 1)


def demonstrated_blade_band(root: Path, train_split_only: bool = True) -> np.ndarray:
    """(phases, BAND_BINS, 2) [m]: the band of heights at which the demonstrations command the spatula's blade
    above where it first meets the bowl under the commanded wok (`stirfry_tasks.agents.blade_resting_height`;
    negative: pressed into it), per phase and bin of phase progress: the BAND_PERCENTILES of the scale-1
    training episodes' heights. Pressed on the bowl while stirring (a, b) and gathering (late d), lifted off
    where the demonstrator turns the food over (late c, early d). (-inf, inf) where a bin holds no step."""
    episodes = read_episodes(root, (ACTION, "phase"))
    heights: list[list[float]] = [[] for _ in range(len(PHASES) * BAND_BINS)]
    for e in _chosen_episodes(root, list(episodes), train_split_only, demonstrated_only=True):
        actions = episodes[e][ACTION].astype(np.float64)
        phase = episodes[e]["phase"][:, 0].astype(int)
        cells = phase * BAND_BINS + band_bin(phase_progress(phase))
        for cell, wok, spatula in zip(cells, actions[:, LEADER], actions[:, FOLLOWER]):
            heights[cell].append(blade_height_above_bowl(wok, spatula))
    band = [np.percentile(h, BAND_PERCENTILES) if h else (-np.inf, np.inf) for h in heights]
    return np.array(band, dtype=np.float64).reshape(len(PHASES), BAND_BINS, 2)


def demonstration_targets(root: Path, repo_id: str, train_split_only: bool = True) -> tuple[float, float]:
    """(camera target, simulator target) of the closed loop, from the demonstrations (the train split's
    scale-1 episodes).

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
    peaks, bias = [], []
    for e in _chosen_episodes(root, list(episodes), train_split_only, demonstrated_only=True):
        cols = episodes[e]
        cycle = cols["cycle"][:, 0].astype(int)
        ep = meta.episodes[e]
        start = ep[f"videos/{IMAGE}/from_timestamp"]
        frames = decode_video_frames(Path(root) / meta.get_video_file_path(e, IMAGE),
                                     [start + float(t) for t in cols["timestamp"][:, 0]], 0.5 / meta.fps,
                                     return_uint8=True)
        measured = [measure(f.permute(1, 2, 0).numpy()) for f in frames]
        seen = np.array([np.nan if m is None else m.displacement for m in measured])
        simulated = cols[ENV_STATE][:, 0].astype(np.float64)
        bias += list((seen - simulated)[np.isfinite(seen)])
        peaks += list(cycle_maxima(simulated, cycle).values())
    if not peaks or not bias:
        raise ValueError(f"{root}: no complete demonstrated cycle in which the vision pipeline saw the wok")
    simulator = float(np.mean(peaks))
    return simulator + float(np.mean(bias)), simulator
