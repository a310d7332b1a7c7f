"""Episodes per minute where users feel the simulator: `stirfry-data generate` and `stirfry-eval`, at 1 and 2
worker processes, and at 2 with every scene drawn at full detail (`STIRFRY_VISUALS=full`: the top camera's
images before the low-polygon meshes of 52d11dc, the baseline in the same run).

Each command runs as a user runs it (its own process, start-up included) into a temporary folder; the
settings alternate (forward, then backward) over `--rounds` so that a slow spell of this shared machine does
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


SETTINGS = (("low", 1), ("low", 2), ("full", 2))  # (STIRFRY_VISUALS, workers)


def timed(cmd: list[str], visuals: str) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL,
                   env={**os.environ, "TQDM_DISABLE": "1", "STIRFRY_VISUALS": visuals})
    return time.perf_counter() - start


def generate(visuals: str, workers: int, tmp: Path) -> tuple[int, float]:
    root = tmp / f"gen_{visuals}_{workers}"
    cmd = [str(BIN / "stirfry-data"), "generate", "--root", str(root), "--demos", str(GENERATE["demos"]),
           "--cycles", str(GENERATE["cycles"]), "--particles", str(GENERATE["particles"]), "--splits", "none",
           "--workers", str(workers), "--overwrite"]
    return GENERATE["demos"], timed(cmd, visuals)


def evaluate(visuals: str, workers: int, tmp: Path, policy: Path, dataset: Path) -> tuple[int, float]:
    cmd = [str(BIN / "stirfry-eval"), "--policy", str(policy), "--dataset", str(dataset), "--methods", EVAL["methods"],
           "--contents", str(EVAL["contents"]), "--episode-length", str(EVAL["episode_length"]), "--videos", "0",
           "--workers", str(workers), "--out", str(tmp / f"eval_{visuals}_{workers}")]
    return EVAL["contents"] * len(EVAL["methods"].split(",")), timed(cmd, visuals)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=1, help="pairs of (1 worker, 2 workers) runs per command")
    parser.add_argument("--policy", type=Path, default=DEMO / "train" / "checkpoints" / "last" / "pretrained_model")
    parser.add_argument("--dataset", type=Path, default=DEMO / "dataset")
    args = parser.parse_args()
    if not (args.policy / "config.json").is_file() or not (args.dataset / "meta" / "info.json").is_file():
        raise SystemExit(f"throughput: no checkpoint at --policy {args.policy} or dataset at --dataset {args.dataset}; "
                         "run `make demo` first (it leaves both in outputs/demo), or pass your own")
    times = {(command, *setting): [] for command in ("generate", "eval") for setting in SETTINGS}
    episodes = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            order = SETTINGS if r % 2 == 0 else SETTINGS[::-1]
            for visuals, w in order:
                episodes["generate"], t = generate(visuals, w, Path(tmp))
                times[("generate", visuals, w)].append(t)
                print(f"generate, {visuals} visuals, {w} worker(s): {t:.1f} s", flush=True)
            for visuals, w in order:
                episodes["eval"], t = evaluate(visuals, w, Path(tmp), args.policy, args.dataset)
                times[("eval", visuals, w)].append(t)
                print(f"stirfry-eval, {visuals} visuals, {w} worker(s): {t:.1f} s", flush=True)
    rows = {}
    for (command, visuals, w), t in times.items():
        rows.setdefault(command, {})[f"{visuals}_visuals_{w}_workers"] = dict(
            seconds=round(sum(t) / len(t), 1), episodes_per_min=round(60 * episodes[command] * len(t) / sum(t), 2))
    for command, r in rows.items():
        rate = {k: v["episodes_per_min"] for k, v in r.items()}
        r["speedup_2_vs_1"] = round(rate["low_visuals_2_workers"] / rate["low_visuals_1_workers"], 2)
        r["speedup_low_vs_full_visuals"] = round(rate["low_visuals_2_workers"] / rate["full_visuals_2_workers"], 2)
    save_result(RESULTS, dict(rounds=args.rounds, cpu_cores=os.cpu_count(), generate=GENERATE | dict(episodes=episodes["generate"]),
                              eval=EVAL | dict(episodes=episodes["eval"]), policy=str(args.policy), dataset=str(args.dataset),
                              rows=rows))


if __name__ == "__main__":
    main()
