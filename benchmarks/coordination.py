"""Coordination learning benchmark: Structured-Transformer vs. a vanilla Transformer (no graph) and an LSTM
seq2seq, same splits, same budget (epochs, windows, optimiser, loss), plus the demonstrator's floor.

Data: `--demos` demonstrator demos, each at the paper's scales (train 0.5-1.5 step 0.1, val 0.65/0.75,
test 0.85): the commanded trajectories a `stirfry-data generate` dataset holds in its `action` column (no
simulation is needed to learn the left -> right mapping). Each model is trained with teacher forcing and
soft-DTW, validated fully auto-regressively every epoch, the best validation epoch is kept, and the test
split is generated fully auto-regressively from the given left motion. Metric: nDTW (metrics.py), aligned
RMSE. Floor: nDTW between two demonstrator samples for the same left motion that differ only in the
demonstrator's own randomness (tremor, coupling jitter).

Writes benchmarks/results/coordination.json, benchmarks/results/coordination_test_rollouts.npz and plots in
outputs/coordination/.   Usage: python benchmarks/coordination.py [--demos 3 --epochs 20 --seed 0]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from bench_common import save_result

from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot_policy_stirfry.baselines import LSTMSeq2Seq
from lerobot_policy_stirfry.metrics import aligned_rmse, ndtw
from lerobot_policy_stirfry.structured_transformer.configuration_structured_transformer import StructuredTransformerConfig
from lerobot_policy_stirfry.structured_transformer.modeling_structured_transformer import StructuredTransformer
from lerobot_policy_stirfry.training import RIGHT, Episode, Normaliser, TrainConfig, generate, train_follower
from stirfry_datasets import demonstrator
from stirfry_datasets.cli import PAPER_SPLITS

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


def floor(demos: int, cycles: int, seed: int, norm: Normaliser) -> float:
    """nDTW between two follower samples for the same (test-scale) left motion."""
    scores = []
    for d in range(demos):
        wok_rng, _ = (np.random.default_rng(s) for s in np.random.SeedSequence(seed + d).spawn(2))
        left, phase, cycle = demonstrator.wok_motion(wok_rng, cycles, 0.02)
        a, b = (demonstrator.follower(left, phase, 0.02, np.random.default_rng(1000 + k)) for k in (0, 1))
        sa = demonstrator.scale_demo(demonstrator.Demo(left, a, phase, cycle), 0.85)
        sb = demonstrator.scale_demo(demonstrator.Demo(left, b, phase, cycle), 0.85)
        scores.append(ndtw(sa.right, sb.right, norm.lo[RIGHT], norm.hi[RIGHT]))
    return float(np.mean(scores))


def models(seed: int):
    feats = dict(input_features={"observation.state": PolicyFeature(FeatureType.STATE, (12,))},
                 output_features={"action": PolicyFeature(FeatureType.ACTION, (12,))}, device="cpu")
    torch.manual_seed(seed)
    yield "structured_transformer", StructuredTransformer(StructuredTransformerConfig(**feats))
    torch.manual_seed(seed)
    yield "vanilla_transformer", StructuredTransformer(StructuredTransformerConfig(use_graph=False, **feats))
    torch.manual_seed(seed)
    yield "lstm_seq2seq", LSTMSeq2Seq()


def plot(histories: dict, rollouts: dict, test: list[Episode]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    PLOTS.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    for name, h in histories.items():
        axes[0].plot(h.train_loss, label=name)
        axes[1].plot(h.val_ndtw, label=name)
    axes[0].set(xlabel="epoch", ylabel="train soft-DTW / step", yscale="log")
    axes[1].set(xlabel="epoch", ylabel="validation nDTW (auto-regressive)", yscale="log")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(PLOTS / "loss_curves.png", dpi=120)
    plt.close(fig)
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    t = np.arange(len(test[0].right)) * 0.02
    for ax, (d, label) in zip(axes, ((0, "right x [m]"), (2, "right z [m]"), (4, "right pitch [rad]"))):
        ax.plot(t, test[0].right[:, d], "k", lw=2, label="demonstration")
        for name, r in rollouts.items():
            ax.plot(t, r[0][:, d], label=name)
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7, ncol=4)
    axes[-1].set_xlabel("time [s] (test split, scale 0.85, fully generated)")
    fig.tight_layout()
    fig.savefig(PLOTS / "test_rollout.png", dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=int, default=3)
    parser.add_argument("--cycles", type=int, default=4)
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--stride", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(2)
    split = episodes_by_split(args.demos, args.cycles, args.seed)
    norm = Normaliser.fit(split["train"])
    cfg = TrainConfig(epochs=args.epochs, stride=args.stride, seed=args.seed)
    results, histories, rollouts = {}, {}, {}
    for name, model in models(args.seed):
        hist = train_follower(model, split["train"], split["val"], norm, cfg, desc=name)
        histories[name] = hist
        row = dict(params=sum(p.numel() for p in model.parameters()), train_seconds=round(hist.seconds, 1),
                   best_epoch=hist.best_epoch)
        for s in ("val", "test"):
            gen = [generate(model, e, norm) for e in split[s]]
            if s == "test":
                rollouts[name] = gen
            nd = [ndtw(g, e.right, norm.lo[RIGHT], norm.hi[RIGHT]) for g, e in zip(gen, split[s])]
            rm = [aligned_rmse(g, e.right, norm.lo[RIGHT], norm.hi[RIGHT]) for g, e in zip(gen, split[s])]
            row[s] = dict(ndtw=round(float(np.mean(nd)), 6), rmse_mm=round(float(np.mean([r[0] for r in rm])), 2),
                          rmse_deg=round(float(np.mean([r[1] for r in rm])), 3))
        results[name] = row
        print(name, row)
    result = dict(
        demos=args.demos, cycles=args.cycles, seed=args.seed, epochs=args.epochs, window=cfg.context,
        stride=cfg.stride, splits={k: len(v) for k, v in split.items()}, paper_ndtw=PAPER_NDTW, goal_ndtw=0.001,
        floor_ndtw=round(floor(args.demos, args.cycles, args.seed, norm), 6), models=results,
        command=f"python benchmarks/coordination.py --demos {args.demos} --epochs {args.epochs} --seed {args.seed}")
    save_result(RESULTS / "coordination.json", result)
    arrays = dict(lo=norm.lo, hi=norm.hi)  # episodes differ in length: one array per episode and model
    for i, e in enumerate(split["test"]):
        arrays[f"left_{i}"], arrays[f"right_truth_{i}"] = e.left, e.right
        for k, v in rollouts.items():
            arrays[f"right_{k}_{i}"] = v[i]
    np.savez_compressed(RESULTS / "coordination_test_rollouts.npz", **arrays)
    plot(histories, rollouts, split["test"])


if __name__ == "__main__":
    main()
