"""Follower inference cost per control step, paper-size Structured-Transformer, batch 1, CPU:

  plan_ahead    what the policy runs: cached keys/values, and the encoder over the leader's known plan once
                per window (one batched pass), so a step runs the decoder alone (IncrementalFollower(plan=...))
  incremental   cached keys/values, the encoder one step at a time (IncrementalFollower() without a plan)
  recompute     the baseline: the whole context window through the model every step

Writes benchmarks/results/follower_latency.json.   Usage: python benchmarks/follower_latency.py
"""

from __future__ import annotations

import time
from pathlib import Path

import torch
from bench_common import save_result

from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot_policy_stirfry.structured_transformer.configuration_structured_transformer import StructuredTransformerConfig
from lerobot_policy_stirfry.structured_transformer.modeling_structured_transformer import (
    IncrementalFollower, StructuredTransformer)

RESULTS = Path(__file__).parent / "results" / "follower_latency.json"


def main() -> None:
    cfg = StructuredTransformerConfig(input_features={"observation.state": PolicyFeature(FeatureType.STATE, (12,))},
                                      output_features={"action": PolicyFeature(FeatureType.ACTION, (12,))}, device="cpu")
    model = StructuredTransformer(cfg).eval()
    steps = 300
    left = torch.randn(1, steps, 6)
    rows = {}

    def per_step_ms(follower: IncrementalFollower) -> float:
        follower.reset(torch.zeros(1, 6))
        for t in range(20):
            follower.step(left[:, t])
        start = time.perf_counter()
        for t in range(20, steps):
            follower.step(left[:, t])
        return (time.perf_counter() - start) / (steps - 20) * 1e3

    for threads in (1, 2):
        torch.set_num_threads(threads)
        with torch.inference_mode():
            plan_ahead = per_step_ms(IncrementalFollower(model, plan=lambda first, end: left[:, first:end]))
            incremental = per_step_ms(IncrementalFollower(model))
            right = torch.zeros(1, cfg.context, 6)
            start = time.perf_counter()
            for _ in range(40):
                model(left[:, : cfg.context], right)
            full = (time.perf_counter() - start) / 40 * 1e3
        rows[f"{threads} thread(s)"] = dict(plan_ahead_ms_per_step=round(plan_ahead, 2),
                                            incremental_ms_per_step=round(incremental, 2),
                                            recompute_context_ms_per_step=round(full, 2),
                                            speedup_plan_ahead=round(full / plan_ahead, 1),
                                            speedup_incremental=round(full / incremental, 1))
    result = dict(context=cfg.context, hidden=cfg.hidden_dim, layers=[cfg.n_encoder_layers, cfg.n_decoder_layers],
                  rows=rows, goal_ms=1.0)
    save_result(RESULTS, result)


if __name__ == "__main__":
    main()
