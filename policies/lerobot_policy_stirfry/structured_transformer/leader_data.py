"""Read the wok demonstrations (commanded left poses + phase labels) of a stirfry LeRobot dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from stirfry_datasets.record import read_episodes


def load_wok_demonstrations(root: Path, train_split_only: bool = True) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """([(T, 6) commanded wok poses], [(T,) phases]) per episode (the train split's, when the dataset has one)."""
    try:
        episodes = read_episodes(root, ("action", "phase"))
    except ValueError as exc:
        raise ValueError(f"{exc}; structured_transformer fits its DMP leader from phase-labelled demonstrations "
                         "(make them with stirfry-data)") from None
    splits_file = Path(root) / "meta" / "stirfry_episodes.json"
    chosen = sorted(episodes)
    if train_split_only and splits_file.exists():
        train = set(json.loads(splits_file.read_text())["splits"]["train"])
        chosen = [e for e in chosen if e in train] or chosen
    return ([episodes[e]["action"][:, :6].astype(np.float64) for e in chosen],
            [episodes[e]["phase"][:, 0].astype(int) for e in chosen])
