"""`make demo`: the main job end to end on small defaults, everything written under outputs/demo/.

  1. scripted stir-fry in StirFry-v1 for every content type: video, delta curves, metrics
  2. demonstrations -> LeRobot dataset       stirfry-data generate (4 demonstrations, each with the paper's scale
                                              splits, copies that keep the demonstration's press: --blade-height kept)
  3. training                                 lerobot-train --policy.type=structured_transformer (train split,
                                              soft-DTW + MSE: --policy.mse_weight=1.0; the blade band a
                                              safety filter only: --policy.blade_band_lowers=false)
  4. coordination                             the spatula fully generated for the test split's wok motion
                                              (nDTW) and for a periodic wok motion outside the training set
                                              (in phase with the demonstrator's response?)
  5. evaluation in simulation                 lerobot-eval --env.type=stirfry (videos, success; the task's whole
                                              episode, the env's target the policy's learned one)
  6. displacement-success evaluation          stirfry-eval: closed loop vs open loop vs demo replay
Stages 2, 3 and 5 run the stock command-line tools, exactly as a user would. Stage 5 runs in the background,
beside stage 6, on one torch thread (its output in lerobot_eval.log): one process simulating leaves a core of two
to stage 6's workers, which are single-threaded too.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from stirfry_datasets.demonstrator import BLADE_HEIGHTS
from stirfry_tasks import episode_length
from stirfry_tasks.content import CONTENT_TYPES
from stirfry_tasks.motions import scripted_stir_fry
from stirfry_tasks.rollout import run_actions
from stirfry_tasks.spec import ACTION, CONTROL_FREQ, DEFAULT_TASK, SPATULA, WOK

from .methods import load_policy
from .plots import plot_displacement, save_video
from .results import save_json
from .scoring import spatula_range

BIN = Path(sys.executable).parent
STAGES = 6
# The demo trains a follower smaller than the paper's (h = 96, 2 + 2 layers; 0.43 M parameters against 3.1 M)
# with a higher learning rate, so that it learns the strokes within the demo's minutes on two cores; the
# benchmarks train the paper's size (benchmarks/coordination.py).
DEMO_FOLLOWER = ("--policy.hidden_dim=96", "--policy.feedforward_dim=192", "--policy.n_encoder_layers=2",
                 "--policy.n_decoder_layers=2", "--policy.optimizer_lr=1e-3")
# Copies that keep the demonstration's press and an MSE term beside soft-DTW, the levers that let the follower's own
# blade keep contact (docs/design.md, "The scaled copies keep the press"); on the demo's recipe they cut the test
# split's nDTW about 4x (docs/results.md, "make demo"). The benchmarks' default recipe is still the paper's.
DEMO_BLADE_HEIGHT, DEMO_MSE_WEIGHT = "kept", 1.0
# The blade band as a safety filter only: it raises a blade commanded deeper than the demonstration presses and
# never lowers one. One demonstration's band is its own press, and lowering the follower's blade onto it at the
# push's speed struck the bowl at 26.6 N (docs/results.md, "Peak force: make demo's checkpoint").
DEMO_BAND = ("--policy.blade_band_lowers=false",)
# Four demonstrations, each with the paper's scaled copies, and 2000 steps: one demonstration's follower struck the
# bowl at up to 15.8 N at the push's start (15.2 N on a fresh content set), four's at under 7 N, with the closed
# loop and lerobot-eval still succeeding (docs/design.md, "make demo's recipe"). The extra demos cost ~1 min.
DEMO_DEMOS, DEMO_TRAIN_STEPS = 4, 2000
# lerobot-train loads each batch's action windows in one worker process while the update runs on the other
# cores' torch threads: on two cores a step takes 0.12 s against 0.17 s with the loading in line (0.09 s of it)
TRAIN_THREADS = max(1, (os.cpu_count() or 2) - 1)


class Stages:
    """Announces each stage and keeps how long each one took (metrics.json: stage_seconds)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self._current: tuple[str, float] | None = None

    def start(self, i: int, name: str, text: str) -> None:
        self.finish()
        print(f"[demo] {i}/{STAGES} {text}", flush=True)
        self._current = (name, time.time())

    def finish(self) -> None:
        if self._current is not None:
            name, started = self._current
            self.seconds[name] = round(time.time() - started, 1)
            self._current = None

    def beside(self, i: int, name: str, text: str, start) -> tuple[subprocess.Popen, threading.Thread]:
        """Announces stage `name`, starts it in the background (`start()` -> its process) and keeps how long that
        process takes, until it exits; join the returned thread before reading its seconds."""
        print(f"[demo] {i}/{STAGES} {text}", flush=True)
        started = time.time()
        proc = start()

        def wait() -> None:
            proc.wait()
            self.seconds[name] = round(time.time() - started, 1)

        waiter = threading.Thread(target=wait, daemon=True)
        waiter.start()
        return proc, waiter


def _shown(cmd, threads: int | None, redirect: str = "") -> tuple[list[str], dict | None]:
    """Prints the command as a shell would run it; returns its arguments and its environment (`threads`: its
    torch threads, OMP_NUM_THREADS; None: this process's environment)."""
    env = None if threads is None else {**os.environ, "OMP_NUM_THREADS": str(threads)}
    args = [str(c) for c in cmd]
    print("  $ " + ("" if env is None else f"OMP_NUM_THREADS={threads} ") + " ".join(args) + redirect, flush=True)
    return args, env


def sh(*cmd, threads: int | None = None) -> None:
    """Runs a command, failing the demo where it fails; `threads`: its torch threads (OMP_NUM_THREADS)."""
    args, env = _shown(cmd, threads)
    subprocess.run(args, check=True, env=env)


def sh_background(*cmd, log: Path, threads: int) -> subprocess.Popen:
    """Starts a command with its output in `log`; `threads`: its torch threads (OMP_NUM_THREADS)."""
    args, env = _shown(cmd, threads, f" > {log} 2>&1 &")
    with log.open("w") as out:
        return subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, env=env)


def joined(proc: subprocess.Popen, waiter: threading.Thread, log: Path) -> None:
    """Waits for a background command; where it failed, fails the demo with its log's tail."""
    waiter.join()
    if proc.returncode != 0:
        raise SystemExit(f"[demo] `{' '.join(proc.args)}` failed ({proc.returncode}); {log} ends:\n"
                         + log.read_text()[-3000:])


def fresh(path: Path) -> Path:
    """An empty output folder (stock LeRobot tools refuse to write into an existing one)."""
    shutil.rmtree(path, ignore_errors=True)
    return path


def scripted_stage(out: Path, cycles: int, seed: int) -> dict:
    actions, *_ = scripted_stir_fry(n_cycles=cycles)
    rollouts = {kind: run_actions(actions, seed=seed, render=kind == "rice", content=kind, progress=f"scripted {kind}")
                for kind in sorted(CONTENT_TYPES)}
    save_video(rollouts["rice"].frames, out / "scripted_rice.mp4", fps=CONTROL_FREQ)
    plot_displacement({k: r.series("displacement") for k, r in rollouts.items()}, out / "scripted_displacement.png")
    return {kind: r.metrics() for kind, r in rollouts.items()}


UNSEEN_HZ, UNSEEN_SECONDS = 0.9, 6.0  # the periodic wok motion outside the training set
IN_PHASE_CORRELATION = 0.5


def coordination_stage(dataset: Path, model: Path, out: Path) -> dict:
    """The trained follower generates the spatula (fully auto-regressive) for the test episode's wok motion,
    and for a periodic wok motion that no demonstration holds, against the demonstrator's noise-free response
    to it: in phase means a correlation with it above IN_PHASE_CORRELATION and a lag within a quarter period."""
    from stirfry_datasets.demonstrator import follower, periodic_wok_motion
    from stirfry_datasets.record import read_episodes, read_splits
    from stirfry_policy.metrics import aligned_rmse, lag_s, ndtw, phase_correlation
    from stirfry_policy.structured_transformer.modeling_structured_transformer import StructuredTransformerPolicy

    policy = StructuredTransformerPolicy.from_pretrained(model)
    splits = read_splits(dataset)["splits"]
    actions = {e: cols[ACTION].astype(np.float64) for e, cols in read_episodes(dataset, (ACTION,)).items()}
    lo, hi = spatula_range(dataset)
    test = actions[splits["test"][0]]
    wok, spatula = test[:, WOK], test[:, SPATULA]
    generated = policy.rollout_follower(wok, spatula[0])
    pos, rot = aligned_rmse(generated, spatula, lo, hi)
    wok_unseen, phase = periodic_wok_motion(UNSEEN_HZ, UNSEEN_SECONDS, 1 / CONTROL_FREQ)
    reference = follower(wok_unseen, phase, 1 / CONTROL_FREQ, None, noise=False)
    unseen = policy.rollout_follower(wok_unseen, reference[0])
    lag, correlation = lag_s(unseen, reference, 1 / CONTROL_FREQ), phase_correlation(unseen, reference)
    _plot_rollout(spatula, generated, out / "test_follower.png", "test split, scale 0.85")
    _plot_rollout(reference, unseen, out / "unseen_follower.png",
                  f"a {UNSEEN_HZ} Hz periodic wok motion; reference: the demonstrator's noise-free response")
    return dict(test_ndtw=round(ndtw(generated, spatula, lo, hi), 5), rmse_mm=round(pos, 1), rmse_deg=round(rot, 2),
                unseen_hz=UNSEEN_HZ, unseen_ndtw=round(ndtw(unseen, reference, lo, hi), 5),
                unseen_lag_ms=round(1000 * lag), unseen_correlation=round(correlation, 3),
                unseen_in_phase=bool(correlation > IN_PHASE_CORRELATION and abs(lag) <= 0.25 / UNSEEN_HZ))


def _plot_rollout(truth: np.ndarray, generated: np.ndarray, path: Path, what: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    t = np.arange(len(truth)) / CONTROL_FREQ
    for ax, (d, label) in zip(axes, ((0, "spatula x [m]"), (2, "spatula z [m]"), (4, "spatula pitch [rad]"))):
        ax.plot(t, truth[:, d], "k", lw=2, label="demonstrator")
        ax.plot(t, generated[:, d], "r", label="Structured-Transformer (generated)")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel(f"time [s] ({what})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("outputs/demo"))
    parser.add_argument("--cycles", type=int, default=4)
    parser.add_argument("--demos", type=int, default=DEMO_DEMOS,
                        help="demonstrations, each with the paper's scaled copies (stirfry-data generate --demos)")
    parser.add_argument("--train-steps", type=int, default=DEMO_TRAIN_STEPS)
    parser.add_argument("--eval-episodes", type=int, default=2)
    parser.add_argument("--contents", type=int, default=3, help="randomised contents for stirfry-eval")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--blade-height", choices=BLADE_HEIGHTS, default=DEMO_BLADE_HEIGHT,
                        help="the dataset's scaled copies: keeping the demonstration's press (the default), or the "
                             "paper's, which scale it with the wok (stirfry-data generate --blade-height)")
    parser.add_argument("--mse-weight", type=float, default=DEMO_MSE_WEIGHT,
                        help="the follower's loss: the paper's soft-DTW plus this weight of MSE "
                             "(--policy.mse_weight; 0: the paper's loss alone)")
    parser.add_argument("--results", type=Path, help="also write the summary here, with the commit "
                        "(benchmarks/results/demo.json: the demo's figures in docs/results.md)")
    args = parser.parse_args(argv)
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    summary, stages = {}, Stages()

    stages.start(1, "scripted", "scripted stir-fry in StirFry-v1 (every content type)")
    summary["scripted"] = scripted_stage(out, args.cycles, args.seed)

    stages.start(2, "dataset", f"{args.demos} demonstrations -> LeRobot dataset (paper splits of each: train 0.5-1.5, val 0.65/0.75, test 0.85)")
    dataset = out / "dataset"
    sh(BIN / "stirfry-data", "generate", "--root", dataset, "--demos", args.demos, "--cycles", args.cycles,
       "--seed", args.seed, "--blade-height", args.blade_height, "--workers", 2, "--overwrite")
    from stirfry_datasets.record import read_splits

    train_eps = read_splits(dataset)["splits"]["train"]

    stages.start(3, "train", f"lerobot-train --policy.type=structured_transformer ({args.train_steps} steps, train split, "
                 "the demo's small follower)")
    train_dir = fresh(out / "train")
    sh(BIN / "lerobot-train", "--policy.type=structured_transformer", "--dataset.repo_id=local/stirfry",
       f"--dataset.root={dataset}", f"--dataset.episodes={json.dumps(train_eps).replace(' ', '')}",
       f"--steps={args.train_steps}", "--batch_size=8", f"--output_dir={train_dir}", "--policy.device=cpu",
       "--wandb.enable=false", "--num_workers=1", f"--save_freq={args.train_steps}", "--log_freq=100",
       f"--seed={args.seed}", f"--policy.mse_weight={args.mse_weight}", *DEMO_FOLLOWER, *DEMO_BAND,
       threads=TRAIN_THREADS)
    model = train_dir / "checkpoints" / "last" / "pretrained_model"

    stages.start(4, "coordination", "coordination on the test split (spatula fully generated from the wok motion)")
    summary["coordination"] = coordination_stage(dataset, model, out)
    c = summary["coordination"]
    print(f"  test nDTW {c['test_ndtw']} (paper 0.003); on a {c['unseen_hz']} Hz wok motion outside the training "
          f"set: {'in phase' if c['unseen_in_phase'] else 'NOT in phase'} (correlation {c['unseen_correlation']}, "
          f"lag {c['unseen_lag_ms']} ms)")
    stages.finish()

    eval_dir = fresh(out / "eval")
    eval_log = out / "lerobot_eval.log"  # beside eval/: lerobot-eval refuses an output folder that exists
    # the env's success reads the policy's learned target, over the task's whole episode: the closed loop
    # starts below the demonstrated push and needs its rounds (a 250-step episode ended before they did)
    target = load_policy(str(model), None)[0].target.simulator
    lerobot_eval, lerobot_waiter = stages.beside(
        5, "lerobot_eval", f"lerobot-eval --env.type=stirfry ({args.eval_episodes} episodes, videos), in the background "
        f"beside stage 6: its output in {eval_log}", lambda: sh_background(
            BIN / "lerobot-eval", f"--policy.path={model}", "--env.type=stirfry",
            f"--env.episode_length={episode_length(DEFAULT_TASK)}", f"--env.target_displacement={target:.4f}",
            f"--eval.n_episodes={args.eval_episodes}", f"--eval.batch_size={args.eval_episodes}",
            "--policy.device=cpu", f"--output_dir={eval_dir}", f"--seed={args.seed}", log=eval_log, threads=1))

    stages.start(6, "stirfry_eval", f"stirfry-eval: closed loop vs open loop vs demo replay on {args.contents} randomised contents")
    loop_dir = fresh(out / "closed_loop")
    try:
        sh(BIN / "stirfry-eval", f"--policy={model}", f"--dataset={dataset}", f"--contents={args.contents}",
           "--methods=closed_loop,open_loop,replay", f"--seed={args.seed}", f"--out={loop_dir}", "--videos=1",
           "--workers=2")
    except BaseException:  # the demo stops here: so does the background stage
        lerobot_eval.terminate()
        raise
    summary["closed_loop"] = json.loads((loop_dir / "results.json").read_text())["methods"]
    stages.finish()
    joined(lerobot_eval, lerobot_waiter, eval_log)
    summary["lerobot_eval"] = json.loads((eval_dir / "eval_info.json").read_text())["overall"]
    summary["side_by_side"] = [["lerobot_eval", "stirfry_eval"]]
    summary["stage_seconds"] = stages.seconds
    summary["minutes"] = round((time.time() - start) / 60, 1)
    save_json(summary, out / "metrics.json")
    if args.results is not None:
        from stirfry_tasks.provenance import commit_stamp

        commit = commit_stamp()
        save_json({**summary, "command": "python -m stirfry_eval.demo " + " ".join(argv if argv is not None else sys.argv[1:]),
                   "commit": commit}, args.results)
        for plot in ("test_follower.png", "unseen_follower.png"):  # beside it, for the results document
            shutil.copyfile(out / plot, args.results.with_name(f"{args.results.stem}_{plot}"))

    print("[demo] summary")
    for kind, m in summary["scripted"].items():
        print(f"  scripted {kind:<11} cycle max delta {m['cycle_max_displacement']}  spill {m['spilled_particles']}")
    c, e = summary["coordination"], summary["lerobot_eval"]
    print(f"  follower on test split: nDTW {c['test_ndtw']}, aligned RMSE {c['rmse_mm']} mm / {c['rmse_deg']} deg; "
          f"{c['unseen_hz']} Hz unseen wok motion: correlation {c['unseen_correlation']}, lag {c['unseen_lag_ms']} ms")
    print(f"  lerobot-eval: {e['n_episodes']} episodes, success {e['pc_success']} %, videos in {eval_dir}/videos")
    for method, m in summary["closed_loop"].items():
        print(f"  stirfry-eval {method:<11} success {m['success_pc']} % (within 3 rounds {m['success_within_3_rounds_pc']} %), "
              f"|delta - target| {m['final_abs_error']}, spill episodes {m['spill_episodes']}, nDTW {m['coordination_ndtw']}")
    print("  stages [s]: " + ", ".join(f"{k} {v}" for k, v in stages.seconds.items()))
    print(f"[demo] done in {summary['minutes']} min; outputs in {out}/ (metrics.json, *.png, *.mp4)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
