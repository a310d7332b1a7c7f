"""Dataset throughput: frames/s of `generate` (sim + top camera + video encoding) and of a hand-recording
import, against the bare simulation of the same actions in the same process; dataset MB per demo-minute.

Writes benchmarks/results/dataset_speed.json.   Usage: python benchmarks/dataset_speed.py [--cycles 4]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import gymnasium as gym

from bench_common import save_result
import stirfry_tasks
from stirfry_datasets import demonstrator, importers
from stirfry_datasets.record import EpisodeSpec, write_dataset

RESULTS = Path(__file__).parent / "results" / "dataset_speed.json"


def folder_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=4)
    args = parser.parse_args()
    demo = demonstrator.sample_demo(0, n_cycles=args.cycles)
    frames = len(demo.actions)
    # the baseline steps the env itself, with no observation read: what the writer adds is measured against it
    env = gym.make("StirFry-v1", obs_mode="state", render_backend="cpu")
    env.reset(seed=0)
    start = time.perf_counter()
    for a in demo.actions:
        env.step(a)
    bare = frames / (time.perf_counter() - start)
    env.close()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        start = time.perf_counter()
        root = write_dataset(tmp / "gen", "local/bench", [EpisodeSpec(demo.actions, demo.phase, demo.cycle)])
        generate = frames / (time.perf_counter() - start)
        size = folder_mb(root)
        importers.export_hands_csv(tmp / "hands.csv", demo.left, demo.right)
        start = time.perf_counter()
        spec = importers.hands_to_episode(tmp / "hands.csv", importers.HandMapping(scale=1.0), "rice", 0)
        write_dataset(tmp / "imp", "local/bench", [spec])
        imported = len(spec.actions) / (time.perf_counter() - start)
    minutes = frames / stirfry_tasks.CONTROL_FREQ / 60
    result = dict(
        frames=frames, image="96x96 top camera at 10 Hz, AV1 video", particles=200,
        bare_sim_frames_per_s=round(bare, 1), generate_frames_per_s=round(generate, 1),
        generate_vs_bare_sim=round(generate / bare, 3), import_hands_frames_per_s=round(imported, 1),
        import_vs_bare_sim=round(imported / bare, 3), mb_per_demo_minute=round(size / minutes, 2))
    save_result(RESULTS, result)


if __name__ == "__main__":
    main()
