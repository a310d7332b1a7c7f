"""Coordination learning benchmark: Structured-Transformer vs. a vanilla Transformer (no graph), an LSTM
seq2seq (same splits, same budget: epochs, windows, optimiser, loss), a relative-frame ridge regression (the
spatula in the wok's frame from the wok's recent motion, closed form) and LeRobot's ACT, plus the floor.

Data: `--demos` demonstrator demos, each at the paper's scales (train 0.5-1.5 step 0.1, val 0.65/0.75,
test 0.85): the commanded trajectories a `stirfry-data generate` dataset holds in its `action` column (no
simulation is needed to learn the left -> right mapping). Each model is trained with teacher forcing and
soft-DTW, validated fully auto-regressively every epoch, the best validation epoch is kept, and the test
split is generated fully auto-regressively from the given left motion. Metrics: nDTW (metrics.py), aligned
RMSE, and the two that do not forgive timing: unwarped RMSE and the lag behind the demonstration. Floor: nDTW between two demonstrator samples for the same left motion that differ only in the
demonstrator's own randomness (tremor, coupling jitter).

ACT is trained with stock lerobot-train on a `stirfry-data generate` dataset of the same demos (same seeds,
so its splits hold the same commanded trajectories; checked), on the train split. It maps observations to
both arms, so "left given, right generated" means: in StirFry-v1, the wok executes the test episode's left
motion, the spatula executes ACT's right output, ACT observes the result (camera, tool poses) and its left
output is discarded.

Writes benchmarks/results/coordination.json, benchmarks/results/coordination_test_rollouts.npz, the test
rollout plot benchmarks/results/coordination_test_rollout.png and the loss curves in outputs/coordination/.
`--models` retrains only the listed models and keeps the others' results from the
previous run. `--set FIELD=VALUE` changes a structured_transformer config field of both Transformers (an
ablation; give it its own `--results DIR`).   Usage: python benchmarks/coordination.py [--demos 3 --epochs 20
--seed 0] [--act CKPT --act-dataset DIR] [--set feedforward_dim=420 --results outputs/coordination_ff420]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from bench_common import save_result

from lerobot.configs.types import FeatureType, PolicyFeature
from stirfry_policy.baselines import LSTMSeq2Seq, RelativeFrameRidge
from stirfry_policy.metrics import aligned_rmse, lag_s, ndtw, unwarped_rmse
from stirfry_policy.structured_transformer.configuration_structured_transformer import StructuredTransformerConfig
from stirfry_policy.structured_transformer.network import StructuredTransformer
from stirfry_datasets import demonstrator
from stirfry_datasets.cli import PAPER_SPLITS
from stirfry_eval.cli import parse_overrides
from stirfry_policy.normalise import PoseNormaliser
from stirfry_policy.structured_transformer.features import ACTION, FOLLOWER, IMAGE, POSES, STATE
from stirfry_policy.training import Episode, TrainConfig, fit_normaliser, generate, train_follower
from stirfry_tasks.spec import CONTROL_FREQ

RESULTS = Path(__file__).parent / "results"
PLOTS = Path("outputs/coordination")
PAPER_NDTW = 0.003


def episodes_by_split(demos: int, cycles: int, seed: int) -> dict[str, list[Episode]]:
    split = {"train": [], "val": [], "test": []}
    for d in range(demos):
        demo = demonstrator.sample_demo(seed + d, n_cycles=cycles)
        for name, scale in PAPER_SPLITS:
            s = demonstrator.scale_demo(demo, scale)
            split[name].append(Episode(s.left, s.right))
    return split


def timing(generated: list[np.ndarray], truth: list[np.ndarray]) -> dict:
    """The measures that do not warp: unwarped RMSE and the lag behind the demonstration (means over episodes)."""
    rm = [unwarped_rmse(g, t) for g, t in zip(generated, truth)]
    return dict(unwarped_rmse_mm=round(float(np.mean([r[0] for r in rm])), 2),
                unwarped_rmse_deg=round(float(np.mean([r[1] for r in rm])), 3),
                lag_ms=round(1000 * float(np.mean([lag_s(g, t, 1 / CONTROL_FREQ) for g, t in zip(generated, truth)])), 1))


def floor_timing(demos: int, cycles: int, seed: int) -> dict:
    """`timing` between two follower samples for the same (test-scale) left motion."""
    pairs = []
    for d in range(demos):
        wok_rng, _ = (np.random.default_rng(s) for s in np.random.SeedSequence(seed + d).spawn(2))
        left, phase, cycle = demonstrator.wok_motion(wok_rng, cycles, 0.02)
        a, b = (demonstrator.scale_demo(demonstrator.Demo(left, demonstrator.follower(
            left, phase, 0.02, np.random.default_rng(1000 + k)), phase, cycle), 0.85).right for k in (0, 1))
        pairs.append((a, b))
    return timing([a for a, _ in pairs], [b for _, b in pairs])


def floor(demos: int, cycles: int, seed: int, norm: PoseNormaliser) -> float:
    """nDTW between two follower samples for the same (test-scale) left motion."""
    scores = []
    for d in range(demos):
        wok_rng, _ = (np.random.default_rng(s) for s in np.random.SeedSequence(seed + d).spawn(2))
        left, phase, cycle = demonstrator.wok_motion(wok_rng, cycles, 0.02)
        a, b = (demonstrator.follower(left, phase, 0.02, np.random.default_rng(1000 + k)) for k in (0, 1))
        sa = demonstrator.scale_demo(demonstrator.Demo(left, a, phase, cycle), 0.85)
        sb = demonstrator.scale_demo(demonstrator.Demo(left, b, phase, cycle), 0.85)
        scores.append(ndtw(sa.right, sb.right, norm.lo[FOLLOWER], norm.hi[FOLLOWER]))
    return float(np.mean(scores))


def act_rollouts(checkpoint: Path, dataset: Path, test: list[Episode]) -> tuple[list[np.ndarray], int]:
    """ACT's generated right poses for each test episode (the wok follows the given left motion in the simulator)."""
    from stirfry_datasets.record import read_episodes, read_splits, task_string
    from stirfry_eval.lerobot_env import lerobot_observation
    from stirfry_eval.methods import load_policy, policy_action
    from stirfry_tasks.rollout import TaskRollout

    policy, pre, post = load_policy(str(checkpoint), None)
    meta = read_splits(dataset)
    records = {r["episode_index"]: r for r in meta["episodes"]}
    actions = read_episodes(dataset, (ACTION,))
    out = []
    for e, episode in zip(meta["splits"]["test"], test):
        given = np.concatenate([episode.left, episode.right], 1)
        if actions[e][ACTION].shape != given.shape or not np.allclose(actions[e][ACTION], given, atol=1e-4):
            raise ValueError(f"{dataset}: test episode {e} is not this benchmark's test demo; generate it with "
                             "`stirfry-data generate` with the same --demos/--cycles/--seed")
        content = records[e]["content"]
        with TaskRollout(content=content, max_episode_steps=len(given), render_size=256,
                         camera_size=policy.config.input_features[IMAGE].shape[-1]) as rollout:
            obs, _ = rollout.reset(seed=records[e]["env_seed"], target_displacement=0.35)
            policy.reset()
            right = []
            for t in range(len(given)):
                action = policy_action(policy, pre, post, lerobot_observation(obs), task_string(content))
                right.append(action[FOLLOWER])
                obs, _ = rollout.step(np.concatenate([episode.left[t], action[FOLLOWER]]))
        out.append(np.stack(right))
    return out, sum(p.numel() for p in policy.parameters())


def models(seed: int, changes: dict):
    feats = dict(input_features={STATE: PolicyFeature(FeatureType.STATE, (POSES,))},
                 output_features={ACTION: PolicyFeature(FeatureType.ACTION, (POSES,))}, device="cpu", **changes)
    torch.manual_seed(seed)
    yield "structured_transformer", StructuredTransformer(StructuredTransformerConfig(**feats))
    torch.manual_seed(seed)
    yield "vanilla_transformer", StructuredTransformer(StructuredTransformerConfig(use_graph=False, **feats))
    torch.manual_seed(seed)
    yield "lstm_seq2seq", LSTMSeq2Seq()


def plot(histories: dict, rollouts: dict, test: list[Episode], results: Path, curves: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves.mkdir(parents=True, exist_ok=True)
    if histories:  # (a run that retrains nothing keeps the previous loss curves)
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
        for name, h in histories.items():
            axes[0].plot(h.train_loss, label=name)
            axes[1].plot(h.val_ndtw, label=name)
        axes[0].set(xlabel="epoch", ylabel="train soft-DTW / step", yscale="log")
        axes[1].set(xlabel="epoch", ylabel="validation nDTW (auto-regressive)", yscale="log")
        axes[1].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(curves / "loss_curves.png", dpi=120)
        plt.close(fig)
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    t = np.arange(len(test[0].right)) / CONTROL_FREQ
    for ax, (d, label) in zip(axes, ((0, "right x [m]"), (2, "right z [m]"), (4, "right pitch [rad]"))):
        ax.plot(t, test[0].right[:, d], "k", lw=2, label="demonstration")
        for name, r in rollouts.items():
            ax.plot(t, r[0][:, d], label=name)
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7, ncol=4)
    axes[-1].set_xlabel("time [s] (test split, scale 0.85, fully generated)")
    fig.tight_layout()
    fig.savefig(results / "coordination_test_rollout.png", dpi=100)  # committed: docs/results.md shows it
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=int, default=3)
    parser.add_argument("--cycles", type=int, default=4)
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--stride", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--models", default="structured_transformer,vanilla_transformer,lstm_seq2seq,relative_frame_ridge,act")
    parser.add_argument("--act", type=Path, help="ACT checkpoint: stock lerobot-train on --act-dataset's train split")
    parser.add_argument("--act-dataset", type=Path, help="stirfry-data generate --demos D --cycles C --seed S")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                        help="a structured_transformer config field for both Transformers (repeatable)")
    parser.add_argument("--results", type=Path, default=RESULTS, help="where the json, npz and plot go")
    args = parser.parse_args()
    changes = {name: type(getattr(StructuredTransformerConfig, name))(value)  # 420.0 -> 420 for an int field
               for name, value in parse_overrides(parser, args.overrides)}
    results_dir = args.results
    results_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(2)
    wanted = set(args.models.split(","))
    split = episodes_by_split(args.demos, args.cycles, args.seed)
    norm = fit_normaliser(split["train"])
    cfg = TrainConfig(epochs=args.epochs, stride=args.stride, seed=args.seed)
    previous = json.loads((results_dir / "coordination.json").read_text()) if (results_dir / "coordination.json").exists() else {}
    kept = {k: v for k, v in previous.get("models", {}).items() if k not in wanted}
    old_arrays = dict(np.load(results_dir / "coordination_test_rollouts.npz")) if kept else {}
    results, histories, rollouts = {}, {}, {}

    def score(name: str, row: dict, generated: dict[str, list[np.ndarray]]) -> None:
        for s, gen in generated.items():
            nd = [ndtw(g, e.right, norm.lo[FOLLOWER], norm.hi[FOLLOWER]) for g, e in zip(gen, split[s])]
            rm = [aligned_rmse(g, e.right, norm.lo[FOLLOWER], norm.hi[FOLLOWER]) for g, e in zip(gen, split[s])]
            row[s] = dict(ndtw=round(float(np.mean(nd)), 6), rmse_mm=round(float(np.mean([r[0] for r in rm])), 2),
                          rmse_deg=round(float(np.mean([r[1] for r in rm])), 3),
                          **timing(gen, [e.right for e in split[s]]))
        rollouts[name] = generated["test"]
        results[name] = row
        print(name, row)

    for name, model in models(args.seed, changes):
        if name not in wanted:
            continue
        hist = train_follower(model, split["train"], split["val"], norm, cfg, desc=name)
        histories[name] = hist
        score(name, dict(params=sum(p.numel() for p in model.parameters()), train_seconds=round(hist.seconds, 1),
                         best_epoch=hist.best_epoch),
              {s: [generate(model, e, norm) for e in split[s]] for s in ("val", "test")})
    if "relative_frame_ridge" in wanted:
        start = time.perf_counter()
        ridge = RelativeFrameRidge().fit([e.left for e in split["train"]], [e.right for e in split["train"]])
        score("relative_frame_ridge", dict(params=int(ridge.weights.size), train_seconds=round(time.perf_counter() - start, 1)),
              {s: [ridge.rollout_follower(e.left) for e in split[s]] for s in ("val", "test")})
    if "act" in wanted and args.act is not None:
        generated, params = act_rollouts(args.act, args.act_dataset, split["test"])
        train_cfg = json.loads((args.act / "train_config.json").read_text())
        score("act", dict(params=params, checkpoint=str(args.act), train_steps=train_cfg["steps"],
                          batch_size=train_cfg["batch_size"], protocol="in StirFry-v1, wok on the given left motion"),
              {"test": generated})
    elif "act" in wanted:
        print("no --act checkpoint: ACT left out")
    for name, row in kept.items():  # not retrained this run: results and rollouts of the previous run
        results[name] = {**row, "kept_from_commit": row.get("kept_from_commit", previous.get("commit"))}
        rollouts[name] = [old_arrays[f"right_{name}_{i}"] for i in range(len(split["test"]))]
        results[name]["test"] = {**row["test"], **timing(rollouts[name], [e.right for e in split["test"]])}
    order = ["structured_transformer", "vanilla_transformer", "lstm_seq2seq", "relative_frame_ridge", "act"]
    results = {k: results[k] for k in order if k in results}
    result = dict(
        demos=args.demos, cycles=args.cycles, seed=args.seed, epochs=args.epochs, window=cfg.context,
        stride=cfg.stride, splits={k: len(v) for k, v in split.items()}, paper_ndtw=PAPER_NDTW, goal_ndtw=0.001,
        floor_ndtw=round(floor(args.demos, args.cycles, args.seed, norm), 6),
        floor_timing=floor_timing(args.demos, args.cycles, args.seed), models=results,
        command=f"python benchmarks/coordination.py --demos {args.demos} --epochs {args.epochs} --seed {args.seed}"
                + (f" --act {args.act} --act-dataset {args.act_dataset}" if args.act else "")
                + "".join(f" --set {item}" for item in args.overrides)
                + (f" --results {results_dir}" if results_dir != RESULTS else ""),
        config_changes=changes)
    save_result(results_dir / "coordination.json", result)
    arrays = dict(lo=norm.lo, hi=norm.hi)  # episodes differ in length: one array per episode and model
    for i, e in enumerate(split["test"]):
        arrays[f"left_{i}"], arrays[f"right_truth_{i}"] = e.left, e.right
        for k, v in rollouts.items():
            arrays[f"right_{k}_{i}"] = v[i]
    np.savez_compressed(results_dir / "coordination_test_rollouts.npz", **arrays)
    plot(histories, rollouts, split["test"], results_dir, PLOTS if results_dir == RESULTS else results_dir)


if __name__ == "__main__":
    main()
