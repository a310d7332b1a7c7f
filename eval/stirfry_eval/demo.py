"""`make demo`: the main job end to end on small defaults, everything written under outputs/demo/.

  1. scripted stir-fry in StirFry-v1 for every content type: video, delta curves, metrics
  2. demonstrations -> LeRobot dataset       stirfry-data generate (the paper's scale splits)
  3. training                                 lerobot-train --policy.type=structured_transformer (train split)
  4. coordination on the test split           fully generated spatula motion vs the demonstration (nDTW)
  5. evaluation in simulation                 lerobot-eval --env.type=stirfry (videos, success)
  6. displacement-success evaluation          stirfry-eval: closed loop vs open loop vs demo replay
Stages 2, 3 and 5 run the stock command-line tools, exactly as a user would.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from stirfry_tasks.content import CONTENT_TYPES
from stirfry_tasks.motions import scripted_stir_fry
from stirfry_tasks.rollout import run_actions
from stirfry_tasks.spec import ACTION, CONTROL_FREQ, SPATULA, WOK

from .plots import plot_displacement, save_video
from .results import save_json
from .scoring import spatula_range

BIN = Path(sys.executable).parent
STAGES = 6


def stage(i: int, text: str) -> None:
    print(f"[demo] {i}/{STAGES} {text}", flush=True)


def sh(*cmd) -> None:
    print("  $ " + " ".join(str(c) for c in cmd), flush=True)
    subprocess.run([str(c) for c in cmd], check=True)


def fresh(path: Path) -> Path:
    """An empty output folder (stock LeRobot tools refuse to write into an existing one)."""
    import shutil

    shutil.rmtree(path, ignore_errors=True)
    return path


def scripted_stage(out: Path, cycles: int, seed: int) -> dict:
    actions, *_ = scripted_stir_fry(n_cycles=cycles)
    rollouts = {kind: run_actions(actions, seed=seed, render=kind == "rice", content=kind, progress=f"scripted {kind}")
                for kind in sorted(CONTENT_TYPES)}
    save_video(rollouts["rice"].frames, out / "scripted_rice.mp4", fps=CONTROL_FREQ)
    plot_displacement({k: r.series("displacement") for k, r in rollouts.items()}, out / "scripted_displacement.png")
    return {kind: r.metrics() for kind, r in rollouts.items()}


def coordination_stage(dataset: Path, model: Path, out: Path) -> dict:
    """The trained follower generates the spatula for the test episode's wok motion (fully auto-regressive)."""
    from stirfry_policy.metrics import aligned_rmse, ndtw
    from stirfry_datasets.record import read_episodes, read_splits
    from stirfry_policy.structured_transformer.modeling_structured_transformer import StructuredTransformerPolicy

    policy = StructuredTransformerPolicy.from_pretrained(model)
    splits = read_splits(dataset)["splits"]
    actions = {e: cols[ACTION].astype(np.float64) for e, cols in read_episodes(dataset, (ACTION,)).items()}
    lo, hi = spatula_range(dataset)
    test = actions[splits["test"][0]]
    wok, spatula = test[:, WOK], test[:, SPATULA]
    generated = policy.rollout_follower(wok, spatula[0])
    pos, rot = aligned_rmse(generated, spatula, lo, hi)
    _plot_rollout(spatula, generated, out / "test_follower.png")
    return dict(test_ndtw=round(ndtw(generated, spatula, lo, hi), 5), rmse_mm=round(pos, 1), rmse_deg=round(rot, 2))


def _plot_rollout(truth: np.ndarray, generated: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    t = np.arange(len(truth)) / CONTROL_FREQ
    for ax, (d, label) in zip(axes, ((0, "spatula x [m]"), (2, "spatula z [m]"), (4, "spatula pitch [rad]"))):
        ax.plot(t, truth[:, d], "k", lw=2, label="demonstration")
        ax.plot(t, generated[:, d], "r", label="Structured-Transformer (generated)")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time [s] (test split, scale 0.85)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("outputs/demo"))
    parser.add_argument("--cycles", type=int, default=4)
    parser.add_argument("--train-steps", type=int, default=600)
    parser.add_argument("--eval-episodes", type=int, default=2)
    parser.add_argument("--contents", type=int, default=3, help="randomised contents for stirfry-eval")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    summary = {}

    stage(1, "scripted stir-fry in StirFry-v1 (every content type)")
    summary["scripted"] = scripted_stage(out, args.cycles, args.seed)

    stage(2, "demonstrations -> LeRobot dataset (paper splits: train 0.5-1.5, val 0.65/0.75, test 0.85)")
    dataset = out / "dataset"
    sh(BIN / "stirfry-data", "generate", "--root", dataset, "--demos", "1", "--cycles", args.cycles,
       "--seed", args.seed, "--overwrite")
    from stirfry_datasets.record import read_splits

    train_eps = read_splits(dataset)["splits"]["train"]

    stage(3, f"lerobot-train --policy.type=structured_transformer ({args.train_steps} steps, train split)")
    train_dir = fresh(out / "train")
    sh(BIN / "lerobot-train", "--policy.type=structured_transformer", "--dataset.repo_id=local/stirfry",
       f"--dataset.root={dataset}", f"--dataset.episodes={json.dumps(train_eps).replace(' ', '')}",
       f"--steps={args.train_steps}", "--batch_size=8", f"--output_dir={train_dir}", "--policy.device=cpu",
       "--wandb.enable=false", "--num_workers=0", f"--save_freq={args.train_steps}", "--log_freq=100",
       f"--seed={args.seed}")
    model = train_dir / "checkpoints" / "last" / "pretrained_model"

    stage(4, "coordination on the test split (spatula fully generated from the wok motion)")
    summary["coordination"] = coordination_stage(dataset, model, out)
    print(f"  test nDTW {summary['coordination']['test_ndtw']} (paper 0.003)")

    stage(5, f"lerobot-eval --env.type=stirfry ({args.eval_episodes} episodes, videos)")
    eval_dir = fresh(out / "eval")
    sh(BIN / "lerobot-eval", f"--policy.path={model}", "--env.type=stirfry", "--env.episode_length=250",
       f"--eval.n_episodes={args.eval_episodes}", f"--eval.batch_size={args.eval_episodes}", "--policy.device=cpu",
       f"--output_dir={eval_dir}", f"--seed={args.seed}")
    summary["lerobot_eval"] = json.loads((eval_dir / "eval_info.json").read_text())["overall"]

    stage(6, f"stirfry-eval: closed loop vs open loop vs demo replay on {args.contents} randomised contents")
    loop_dir = fresh(out / "closed_loop")
    sh(BIN / "stirfry-eval", f"--policy={model}", f"--dataset={dataset}", f"--contents={args.contents}",
       "--methods=closed_loop,open_loop,replay", f"--seed={args.seed}", f"--out={loop_dir}", "--videos=1")
    summary["closed_loop"] = json.loads((loop_dir / "results.json").read_text())["methods"]
    summary["minutes"] = round((time.time() - start) / 60, 1)
    save_json(summary, out / "metrics.json")

    print("[demo] summary")
    for kind, m in summary["scripted"].items():
        print(f"  scripted {kind:<11} cycle max delta {m['cycle_max_displacement']}  spill {m['spilled_particles']}")
    c, e = summary["coordination"], summary["lerobot_eval"]
    print(f"  follower on test split: nDTW {c['test_ndtw']}, aligned RMSE {c['rmse_mm']} mm / {c['rmse_deg']} deg")
    print(f"  lerobot-eval: {e['n_episodes']} episodes, success {e['pc_success']} %, videos in {eval_dir}/videos")
    for method, m in summary["closed_loop"].items():
        print(f"  stirfry-eval {method:<11} success {m['success_pc']} % (within 3 rounds {m['success_within_3_rounds_pc']} %), "
              f"|delta - target| {m['final_abs_error']}, spill episodes {m['spill_episodes']}, nDTW {m['coordination_ndtw']}")
    print(f"[demo] done in {summary['minutes']} min; outputs in {out}/ (metrics.json, *.png, *.mp4)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
