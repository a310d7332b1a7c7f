"""Pre/post-processing: mean/std normalisation of state and action from the dataset stats (LeRobot's own)."""

from __future__ import annotations

from typing import Any

import torch

from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from .configuration_structured_transformer import StructuredTransformerConfig
from .features import ACTION, STATE


def make_structured_transformer_pre_post_processors(
    config: StructuredTransformerConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
    **kwargs,
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    if dataset_stats is not None:
        missing = [k for k in (STATE, ACTION) if k not in dataset_stats]
        if missing:
            raise ValueError(f"dataset stats lack {missing}: structured_transformer normalises them (mean/std)")
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
