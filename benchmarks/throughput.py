"""Episodes per minute where users feel the simulator: `stirfry-data generate` and `stirfry-eval`, at 1 and 2
worker processes, and at 2 with each of the rendering levers undone, in the same run:
- `STIRFRY_RENDERER=per_scene`: the renderer's shared resources made again for every scene, as before dabff6a
  (`render_meshes.keep_renderer`);
- both that and `STIRFRY_VISUALS=full` (every scene at full detail, as before the low-polygon meshes of 52d11dc):
  how the code drew before either lever;
- `STIRFRY_HEAP=scanned`: every garbage collection scans the imported heap, as before the heap was frozen
  (`rollout.freeze_imported_heap`: ManiSkill collects three times an episode);
- `LP_NUM_THREADS=<cores>`: lavapipe's rasteriser threads at Mesa's default, one per core, as before the suite drew
  in the calling thread (`render_meshes.RASTERISER_THREADS`);
- `STIRFRY_BRDF_LUT=sapien`: SAPIEN integrates its BRDF table at each process's first frame, as before the suite
  gave its cameras a zero one (`render_meshes.skip_brdf_table`);
- `STIRFRY_TOP_FRAME=within_step`: the top camera's frame rendered and read back within its step, as before it
  rendered beside the step (`TaskRollout(render_beside=)`); with every other lever undone too, the baseline of
  `speedup_vs_before`.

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


# (STIRFRY_VISUALS, STIRFRY_RENDERER, STIRFRY_HEAP, workers, lavapipe's rasteriser: "calling_thread" or
#  "mesa_default", STIRFRY_BRDF_LUT, STIRFRY_TOP_FRAME)
Setting = tuple[str, str, str, int, str, str, str]
NOW = ("low", "kept", "frozen", 2, "calling_thread", "skipped", "beside")
BEFORE = ("full", "per_scene", "scanned", 2, "mesa_default", "sapien", "within_step")
ONE_WORKER = ("low", "kept", "frozen", 1, "calling_thread", "skipped", "beside")
SCANNED_HEAP = ("low", "kept", "scanned", 2, "calling_thread", "skipped", "beside")
PER_SCENE_RENDERER = ("low", "per_scene", "frozen", 2, "calling_thread", "skipped", "beside")
MESA_RASTERISER = ("low", "kept", "frozen", 2, "mesa_default", "skipped", "beside")
SAPIEN_BRDF_TABLE = ("low", "kept", "frozen", 2, "calling_thread", "sapien", "beside")
FRAME_WITHIN_STEP = ("low", "kept", "frozen", 2, "calling_thread", "skipped", "within_step")
ONE_WORKER_FRAME_WITHIN_STEP = ("low", "kept", "frozen", 1, "calling_thread", "skipped", "within_step")
SETTINGS: tuple[Setting, ...] = (ONE_WORKER, NOW, SCANNED_HEAP, PER_SCENE_RENDERER, MESA_RASTERISER, SAPIEN_BRDF_TABLE,
                                 FRAME_WITHIN_STEP, ONE_WORKER_FRAME_WITHIN_STEP, BEFORE)


def name(setting: Setting) -> str:
    visuals, renderer, heap, workers, rasteriser, brdf, frame = setting
    return (f"{visuals}_visuals_{renderer}_renderer_{heap}_heap_{workers}_workers"
            + ("_mesa_default_rasteriser" if rasteriser == "mesa_default" else "")
            + ("_sapien_brdf_table" if brdf == "sapien" else "")
            + ("_frame_within_step" if frame == "within_step" else ""))


def timed(cmd: list[str], setting: Setting) -> float:
    visuals, renderer, heap, _, rasteriser, brdf, frame = setting
    threads = "0" if rasteriser == "calling_thread" else str(os.cpu_count())
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env={**os.environ, "TQDM_DISABLE": "1", "STIRFRY_VISUALS": visuals,
                                                                   "STIRFRY_RENDERER": renderer, "STIRFRY_HEAP": heap,
                                                                   "LP_NUM_THREADS": threads, "STIRFRY_BRDF_LUT": brdf,
                                                                   "STIRFRY_TOP_FRAME": frame})
    return time.perf_counter() - start


def generate(setting: Setting, tmp: Path) -> tuple[int, float]:
    workers = setting[3]
    root = tmp / f"gen_{name(setting)}"
    cmd = [str(BIN / "stirfry-data"), "generate", "--root", str(root), "--demos", str(GENERATE["demos"]),
           "--cycles", str(GENERATE["cycles"]), "--particles", str(GENERATE["particles"]), "--splits", "none",
           "--workers", str(workers), "--overwrite"]
    return GENERATE["demos"], timed(cmd, setting)


def evaluate(setting: Setting, tmp: Path, policy: Path, dataset: Path) -> tuple[int, float]:
    workers = setting[3]
    cmd = [str(BIN / "stirfry-eval"), "--policy", str(policy), "--dataset", str(dataset), "--methods", EVAL["methods"],
           "--contents", str(EVAL["contents"]), "--episode-length", str(EVAL["episode_length"]), "--videos", "0",
           "--workers", str(workers), "--out", str(tmp / f"eval_{name(setting)}")]
    return EVAL["contents"] * len(EVAL["methods"].split(",")), timed(cmd, setting)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=1, help="runs of every setting per command, alternating forward and backward")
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
            for setting in order:
                episodes["generate"], t = generate(setting, Path(tmp))
                times[("generate", *setting)].append(t)
                print(f"generate, {name(setting)}: {t:.1f} s", flush=True)
            for setting in order:
                episodes["eval"], t = evaluate(setting, Path(tmp), args.policy, args.dataset)
                times[("eval", *setting)].append(t)
                print(f"stirfry-eval, {name(setting)}: {t:.1f} s", flush=True)
    rows = {}
    for (command, *setting), t in times.items():
        rows.setdefault(command, {})[name(tuple(setting))] = dict(
            seconds=round(sum(t) / len(t), 1), episodes_per_min=round(60 * episodes[command] * len(t) / sum(t), 2))
    for command, r in rows.items():
        rate = {k: v["episodes_per_min"] for k, v in r.items()}
        now = rate[name(NOW)]
        r["speedup_2_vs_1"] = round(now / rate[name(ONE_WORKER)], 2)
        r["speedup_kept_vs_per_scene_renderer"] = round(now / rate[name(PER_SCENE_RENDERER)], 2)
        r["speedup_frozen_vs_scanned_heap"] = round(now / rate[name(SCANNED_HEAP)], 2)
        r["speedup_calling_thread_vs_mesa_rasteriser"] = round(now / rate[name(MESA_RASTERISER)], 2)
        r["speedup_zero_vs_sapien_brdf_table"] = round(now / rate[name(SAPIEN_BRDF_TABLE)], 2)
        r["speedup_frame_beside_vs_within_step"] = round(now / rate[name(FRAME_WITHIN_STEP)], 2)
        r["speedup_frame_beside_vs_within_step_1_worker"] = round(rate[name(ONE_WORKER)]
                                                                  / rate[name(ONE_WORKER_FRAME_WITHIN_STEP)], 2)
        r["speedup_vs_before"] = round(now / rate[name(BEFORE)], 2)
    save_result(RESULTS, dict(rounds=args.rounds, cpu_cores=os.cpu_count(), generate=GENERATE | dict(episodes=episodes["generate"]),
                              eval=EVAL | dict(episodes=episodes["eval"]), policy=str(args.policy), dataset=str(args.dataset),
                              rows=rows))


if __name__ == "__main__":
    main()
