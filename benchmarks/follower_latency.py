"""Follower inference cost per control step, paper-size Structured-Transformer, batch 1, CPU:

  plan_ahead        what the policy runs: cached keys/values, the encoder over the leader's known plan once per
                    window (one batched pass), so a step runs the decoder alone, both traced and frozen by
                    TorchScript (IncrementalFollower(plan=...), FrozenWindow)
  plan_ahead_eager  the same in eager PyTorch (the policy's path before the frozen window)
  plan_ahead_keep_half  plan ahead, frozen, its window keeping half its steps when it slides (the default before
                    f6d672c; the default keeps three quarters: a slide every 17 steps instead of 33, each a
                    48-step pass instead of 32)
  incremental       cached keys/values, the encoder one step at a time (IncrementalFollower() without a plan)
  recompute         the baseline: the whole context window through the model every step
  ff840, dec2       plan ahead, frozen, for other followers (random weights; not trained): the feed-forward of
                    4h = 840 (the default is 2h = 420), and 2 decoder layers instead of 3
                    (what a step costs per op vs per weight)

The variants alternate in rounds in the same process, so that a noisy host slows them alike; a row is the
median over rounds of each round's mean per step (window slides and plan encodings included), and the
ratios are taken within rounds. Also reported: the median step (one without a window slide) and the worst
one (a slide).   Writes benchmarks/results/follower_latency.json.
Usage: python benchmarks/follower_latency.py [--rounds 7]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch
from bench_common import save_result

from lerobot.configs.types import FeatureType, PolicyFeature
from stirfry_policy.structured_transformer.configuration_structured_transformer import StructuredTransformerConfig
from stirfry_policy.structured_transformer.features import ACTION, POSES, STATE
from stirfry_policy.structured_transformer.inference import IncrementalFollower
from stirfry_policy.structured_transformer.network import StructuredTransformer

RESULTS = Path(__file__).parent / "results" / "follower_latency.json"
STEPS, WARMUP = 300, 20


def step_times_ms(follower: IncrementalFollower, left: torch.Tensor) -> np.ndarray:
    follower.reset(torch.zeros(1, 6))
    times = []
    for t in range(STEPS):
        start = time.perf_counter()
        follower.step(left[:, t])
        times.append(time.perf_counter() - start)
    return np.array(times[WARMUP:]) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    cfg = StructuredTransformerConfig(input_features={STATE: PolicyFeature(FeatureType.STATE, (POSES,))},
                                      output_features={ACTION: PolicyFeature(FeatureType.ACTION, (POSES,))}, device="cpu")
    torch.manual_seed(0)
    model = StructuredTransformer(cfg).eval()
    smaller = {name: StructuredTransformer(dataclasses.replace(cfg, **change)).eval() for name, change in
               dict(ff840=dict(feedforward_dim=840), dec2=dict(n_decoder_layers=2)).items()}
    left = torch.randn(1, STEPS, 6)
    plan = lambda first, end: left[:, first:end]  # noqa: E731

    def recompute(_: torch.Tensor) -> np.ndarray:
        right = torch.zeros(1, cfg.context, 6)
        times = []
        for _ in range(40):
            start = time.perf_counter()
            model(left[:, : cfg.context], right)
            times.append(time.perf_counter() - start)
        return np.array(times) * 1e3

    variants = dict(plan_ahead=lambda x: step_times_ms(IncrementalFollower(model, plan=plan), x),
                    plan_ahead_eager=lambda x: step_times_ms(IncrementalFollower(model, plan=plan, frozen=False), x),
                    plan_ahead_keep_half=lambda x: step_times_ms(IncrementalFollower(model, plan=plan, keep=cfg.context // 2), x),
                    incremental=lambda x: step_times_ms(IncrementalFollower(model), x),
                    recompute=recompute,
                    **{name: (lambda x, m=m: step_times_ms(IncrementalFollower(m, plan=plan), x)) for name, m in smaller.items()})
    rows = {}
    for threads in (1, 2):
        torch.set_num_threads(threads)
        means = {name: [] for name in variants}
        worst = {name: [] for name in variants}
        typical = {name: [] for name in variants}
        with torch.inference_mode():
            for _ in range(args.rounds):
                for name, run in variants.items():
                    times = run(left)
                    means[name].append(times.mean())
                    worst[name].append(times.max())
                    typical[name].append(np.median(times))
        m = {name: np.array(v) for name, v in means.items()}
        rows[f"{threads} thread(s)"] = {
            **{f"{name}_ms_per_step": round(float(np.median(v)), 3) for name, v in m.items()},
            "plan_ahead_ms_per_step_best_round": round(float(m["plan_ahead"].min()), 3),
            "plan_ahead_median_step_ms": round(float(np.median(typical["plan_ahead"])), 3),  # no slide
            "plan_ahead_worst_step_ms": round(float(np.median(worst["plan_ahead"])), 2),  # a window slide
            "speedup_frozen_vs_eager": round(float(np.median(m["plan_ahead_eager"] / m["plan_ahead"])), 2),
            "cost_vs_keeping_half": round(float(np.median(m["plan_ahead"] / m["plan_ahead_keep_half"])), 2),
            "speedup_vs_recompute": round(float(np.median(m["recompute"] / m["plan_ahead"])), 1)}
    result = dict(context=cfg.context, window_keep=cfg.window_keep_steps, hidden=cfg.hidden_dim,
                  layers=[cfg.n_encoder_layers, cfg.n_decoder_layers],
                  rounds=args.rounds, rows=rows, goal_ms=1.0)
    save_result(RESULTS, result)


if __name__ == "__main__":
    main()
