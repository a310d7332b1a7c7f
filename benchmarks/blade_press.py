"""How far the blade is pressed into the bowl: in a dataset's scaled copies, by scale, and in the followers' command.

Part 1, `--dataset DIR [DIR ...]`: for each dataset, the median height of the recorded spatula's blade above where
it first meets the bowl (`agents.to_bowl_frame`; negative: commanded into the bowl, a press the compliant arm turns
into force), per scale and phase, read from the action column. The paper's augmentation scales the blade's height
with the wok's amplitude; `stirfry-data generate --blade-height kept` keeps the demonstration's at every scale.

Part 2, `--policy CKPT [CKPT ...]`: each structured_transformer checkpoint's commanded blade height per phase on its
leader's plan held at push 0 with a blank camera (`blade_in_wok_frame.commanded`), the blade band off (the
follower's own blade), with the demonstrator's noise-free response to the same plan (`follower(noise=False)`).

Writes benchmarks/results/blade_press.json.
Usage: python benchmarks/blade_press.py --dataset outputs/portion_data outputs/portion_kept_data \
           --policy outputs/st_portion/checkpoints/last/pretrained_model [more]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from bench_common import save_result
from blade_in_wok_frame import commanded
from stirfry_datasets.demonstrator import follower
from stirfry_datasets.record import read_episodes, read_splits
from stirfry_eval.methods import checkpoint_fingerprint, load_policy
from stirfry_tasks.agents import to_bowl_frame
from stirfry_tasks.motions import PHASES
from stirfry_tasks.poses import pose_in_frame
from stirfry_tasks.spec import ACTION, SPATULA, WOK

RESULTS = Path(__file__).parent / "results" / "blade_press.json"


def blade_heights_mm(poses: np.ndarray) -> np.ndarray:
    """(T,) the blade's height above the bowl [mm] of (T, 12) world poses (wok, spatula)."""
    return 1000 * to_bowl_frame(pose_in_frame(poses[:, WOK], poses[:, SPATULA]))[:, 2]


def median_by_phase(height: np.ndarray, phase: np.ndarray) -> dict:
    return {p: round(float(np.median(height[phase == i])), 2) for i, p in enumerate(PHASES) if np.any(phase == i)}


def dataset_rows(root: Path, meta: dict) -> dict:
    """scale -> the median blade height per phase over that scale's episodes, and how many episodes (`meta`: the
    dataset's read_splits)."""
    episodes = {e["episode_index"]: e for e in meta["episodes"]}
    heights: dict[float, list] = {}
    for index, cols in read_episodes(root, (ACTION, "phase")).items():
        heights.setdefault(float(episodes[index]["scale"]), []).append(
            (blade_heights_mm(cols[ACTION].astype(np.float64)), cols["phase"].reshape(-1).astype(int)))
    return {f"{scale:g}": dict(episodes=len(runs), median_height_mm=median_by_phase(
        np.concatenate([h for h, _ in runs]), np.concatenate([p for _, p in runs])))
        for scale, runs in sorted(heights.items())}


def policy_row(path: str) -> tuple[dict, dict]:
    """The checkpoint's commanded median blade height per phase (band off), and the demonstrator's on the same plan."""
    policy, _, _ = load_policy(path, True, (("blade_band", False),))
    poses, phase = commanded(policy, 0.0)
    reference = follower(poses[:, WOK], phase, policy.leader.dt, None, noise=False)
    ours = median_by_phase(blade_heights_mm(poses), phase)
    demonstrator = median_by_phase(blade_heights_mm(np.concatenate([poses[:, WOK], reference], 1)), phase)
    return ours, demonstrator


def trained_on(model: Path) -> dict:
    """The dataset and the loss's MSE weight a checkpoint was trained with (its train_config.json, lerobot-train's)."""
    config = json.loads((model / "train_config.json").read_text())
    root = Path(config["dataset"]["root"])
    return dict(dataset=str(root), dataset_blade_height=blade_height_of(read_splits(root)),
                mse_weight=config["policy"].get("mse_weight", 0.0))


def blade_height_of(meta: dict) -> str:
    """A dataset's `--blade-height`, from its read_splits (`made`; for a dataset written before `made` kept it, its
    card's command, the paper's "scaled" where the card names none)."""
    made = meta["made"]
    return made.get("blade_height") or ("kept" if "--blade-height kept" in made["card"] else "scaled")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", nargs="*", default=[], help="stirfry-data datasets (their roots)")
    parser.add_argument("--policy", nargs="*", default=[], help="structured_transformer checkpoints (pretrained_model folders)")
    args = parser.parse_args()
    if not args.dataset and not args.policy:
        parser.error("give --dataset DIR and/or --policy CKPT")
    for path in [*args.dataset, *args.policy]:
        if not Path(path).is_dir():
            parser.error(f"{path}: no such folder (a dataset root or a pretrained_model folder)")
    datasets = {}
    for root in args.dataset:
        meta = read_splits(Path(root))
        datasets[root] = dict(blade_height=blade_height_of(meta), scales=dataset_rows(Path(root), meta))
    policies = {}
    for path in args.policy:
        ours, demonstrator = policy_row(path)
        policies[path] = dict(checkpoint=checkpoint_fingerprint(path), **trained_on(Path(path)), median_height_mm=ours,
                              demonstrator_median_height_mm=demonstrator)
    save_result(RESULTS, dict(datasets=datasets, policies=policies,
                              plan="the leader's plan held at push 0, blank camera, blade band off"))


if __name__ == "__main__":
    main()
