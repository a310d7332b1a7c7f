"""Read the wok demonstrations (commanded left poses + phase labels) of a stirfry LeRobot dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd


def load_wok_demonstrations(root: Path, train_split_only: bool = True) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """([(T, 6) commanded wok poses], [(T,) phases]) per episode, from the dataset's parquet files."""
    files = sorted(Path(root).glob("data/*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root}: no data/*/*.parquet files; is this a LeRobot v3 dataset?")
    frames = pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)
    if "phase" not in frames.columns:
        raise ValueError(f"{root}: the dataset has no `phase` feature; structured_transformer fits its DMP leader "
                         "from phase-labelled demonstrations (make them with stirfry-data)")
    episodes = sorted(frames["episode_index"].unique())
    splits_file = Path(root) / "meta" / "stirfry_episodes.json"
    if train_split_only and splits_file.exists():
        train = set(json.loads(splits_file.read_text())["splits"]["train"])
        episodes = [e for e in episodes if e in train] or episodes
    trajectories, phases = [], []
    for e in episodes:
        ep = frames[frames["episode_index"] == e].sort_values("frame_index")
        trajectories.append(np.stack(ep["action"].to_numpy())[:, :6].astype(np.float64))
        phases.append(np.array([np.atleast_1d(p)[0] for p in ep["phase"]], dtype=int))
    return trajectories, phases
