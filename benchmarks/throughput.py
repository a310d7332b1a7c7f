"""Episodes per minute where users feel the simulator: `stirfry-data generate` and `stirfry-eval`, at 1 and 2
worker processes.

Each command runs as a user runs it (its own process, start-up included) into a temporary folder; the
worker counts alternate (1, 2, 2, 1, ...) over `--rounds` so that a slow spell of this shared machine does
not favour one. `stirfry-eval` needs a trained checkpoint and its dataset: by default the ones `make demo`
leaves in outputs/demo. Writes benchmarks/results/throughput.json.

Usage: python benchmarks/throughput.py [--rounds 1] [--policy CKPT --dataset DIR]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_common import save_result

RESULTS = Path(__file__).parent / "results" / "throughput.json"
BIN = Path(sys.executable).parent
DEMO = Path("outputs/demo")
GENERATE = dict(demos=4, cycles=2, particles=200)
EVAL = dict(contents=4, methods="replay,closed_loop", episode_length=300)


def timed(cmd: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env={**os.environ, "TQDM_DISABLE": "1"})
    return time.perf_counter() - start


def generate(workers: int, tmp: Path) -> tuple[int, float]:
    root = tmp / f"gen_{workers}"
    cmd = [str(BIN / "stirfry-data"), "generate", "--root", str(root), "--demos", str(GENERATE["demos"]),
           "--cycles", str(GENERATE["cycles"]), "--particles", str(GENERATE["particles"]), "--splits", "none",
           "--workers", str(workers), "--overwrite"]
    return GENERATE["demos"], timed(cmd)


def evaluate(workers: int, tmp: Path, policy: Path, dataset: Path) -> tuple[int, float]:
    cmd = [str(BIN / "stirfry-eval"), "--policy", str(policy), "--dataset", str(dataset), "--methods", EVAL["methods"],
           "--contents", str(EVAL["contents"]), "--episode-length", str(EVAL["episode_length"]), "--videos", "0",
           "--workers", str(workers), "--out", str(tmp / f"eval_{workers}")]
    return EVAL["contents"] * len(EVAL["methods"].split(",")), timed(cmd)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=1, help="pairs of (1 worker, 2 workers) runs per command")
    parser.add_argument("--policy", type=Path, default=DEMO / "train" / "checkpoints" / "last" / "pretrained_model")
    parser.add_argument("--dataset", type=Path, default=DEMO / "dataset")
    args = parser.parse_args()
    if not (args.policy / "config.json").is_file() or not (args.dataset / "meta" / "info.json").is_file():
        raise SystemExit(f"throughput: no checkpoint at --policy {args.policy} or dataset at --dataset {args.dataset}; "
                         "run `make demo` first (it leaves both in outputs/demo), or pass your own")
    times = {("generate", w): [] for w in (1, 2)} | {("eval", w): [] for w in (1, 2)}
    episodes = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            order = (1, 2) if r % 2 == 0 else (2, 1)
            for w in order:
                episodes["generate"], t = generate(w, Path(tmp))
                times[("generate", w)].append(t)
                print(f"generate, {w} worker(s): {t:.1f} s", flush=True)
            for w in order:
                episodes["eval"], t = evaluate(w, Path(tmp), args.policy, args.dataset)
                times[("eval", w)].append(t)
                print(f"stirfry-eval, {w} worker(s): {t:.1f} s", flush=True)
    rows = {}
    for (command, w), t in times.items():
        rows.setdefault(command, {})[f"{w}_workers"] = dict(
            seconds=round(sum(t) / len(t), 1), episodes_per_min=round(60 * episodes[command] * len(t) / sum(t), 2))
    for command, r in rows.items():
        r["speedup_2_vs_1"] = round(r["2_workers"]["episodes_per_min"] / r["1_workers"]["episodes_per_min"], 2)
    save_result(RESULTS, dict(rounds=args.rounds, cpu_cores=os.cpu_count(), generate=GENERATE | dict(episodes=episodes["generate"]),
                              eval=EVAL | dict(episodes=episodes["eval"]), rows=rows))


if __name__ == "__main__":
    main()
