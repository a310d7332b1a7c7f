"""What the policy learns from a stirfry LeRobot dataset besides the follower: the wok demonstrations the DMP
leader is fitted to, and the displacement target of the closed loop."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from stirfry_datasets.record import read_episodes

from ..feedback import cycle_maxima
from ..vision import measure
from .features import ACTION, ENV_STATE, IMAGE, LEADER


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


def demonstration_targets(root: Path, repo_id: str, train_split_only: bool = True) -> tuple[float, float]:
    """(vision target, simulator target): the mean over the demonstrations' cycles of the per-cycle maximum
    displacement, measured by the vision pipeline on the top-camera video (what the closed loop compares
    with), and by the simulator's privileged delta (`observation.environment_state` displacement, for reporting and for
    the env's success threshold)."""
    from lerobot.datasets import LeRobotDatasetMetadata
    from lerobot.datasets.video_utils import decode_video_frames

    episodes = read_episodes(root, ("cycle", ENV_STATE, "timestamp"))
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    if IMAGE not in meta.video_keys:
        raise ValueError(f"{root}: no `{IMAGE}` video; the closed loop learns its target from the top camera "
                         "(record with stirfry-data, or set --policy.feedback=false)")
    vision, privileged = [], []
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
        vision += list(cycle_maxima(seen, cycle).values())
        privileged += list(cycle_maxima(cols[ENV_STATE][:, 0], cycle).values())
    if not vision:
        raise ValueError(f"{root}: no complete demonstrated cycle in which the vision pipeline saw the wok")
    return float(np.mean(vision)), float(np.mean(privileged))
