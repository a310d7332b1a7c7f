"""Incremental inference of the follower: step-by-step generation with a window cache of keys and values,
and the same window traced and frozen by TorchScript for speed.

`IncrementalFollower` is what the policy runs every control step; `FrozenWindow` is its fast path, behind one
seam (`frozen_window(model)`): the outputs are the eager model's, and `IncrementalFollower(frozen=False)`
keeps the eager path.
"""

from __future__ import annotations

import warnings
from typing import Callable

import torch
from torch import Tensor, nn

from .features import POSE_DIM
from .network import StructuredTransformer


def frozen_window(model: StructuredTransformer) -> "FrozenWindow":
    """encode() and decode() of the follower's window, traced and frozen for this model's current weights
    (rebuilt when they change: the key holds every parameter's version counter, its device and dtype)."""
    key = (tuple(p._version for p in model.parameters()), model.head.weight.device, model.head.weight.dtype)
    frozen = model.__dict__.get("_frozen_window")
    if frozen is None or frozen.key != key:
        frozen = model.__dict__["_frozen_window"] = FrozenWindow(model, key)  # not a submodule: no state_dict entry
    return frozen


class _Method(nn.Module):
    """A model method as a module's forward, for torch.jit.trace."""

    def __init__(self, model: StructuredTransformer, method: Callable):
        super().__init__()
        self.model, self.method = model, method

    def forward(self, *args):
        return self.method(self.model, *args)


def _decode_window(model: StructuredTransformer, right_in: Tensor, memory: Tensor, buffers: list[Tensor], at: Tensor,
                   names: list[tuple[str, str, str]]) -> Tensor:
    """model.decode with the window cache given as the flat `buffers` (a traced function takes no dicts)."""
    cache: dict = {}
    for (block, kind, key), buffer in zip(names, buffers):
        cache.setdefault(block, {}).setdefault(kind, {})[key] = buffer
    return model.decode(right_in, memory, cache, at)


class FrozenWindow:
    """The follower's hot path, `encode` over the plan and `decode` over the window cache, traced and frozen by
    TorchScript: a step is some hundred tiny ops at batch 1, which the TorchScript interpreter runs faster than
    Python does, with the same outputs (benchmarks/follower_latency.py measures both). TorchScript is
    deprecated, but it is in every torch lerobot 0.6 allows (< 2.12), and it traces in a fraction of a second
    where torch.compile takes about a minute per process. The window cache is a flat list of buffers
    (`new_cache`); the traced shapes are dynamic in batch and length."""

    def __init__(self, model: StructuredTransformer, key: tuple):
        self.key = key
        _, self.device, self.dtype = key
        memory = torch.zeros(1, model.cfg.context, model.cfg.hidden_dim, device=self.device, dtype=self.dtype)
        right_in = torch.zeros(1, 1, POSE_DIM, device=self.device, dtype=self.dtype)
        at = torch.zeros(1, dtype=torch.long, device=self.device)
        scratch: dict = {}
        with torch.no_grad():
            model.decode(right_in, memory, scratch, at)  # discovers the cache's layout
        names = [(block, kind, name) for block, kinds in scratch.items() for kind, buffers in kinds.items() for name in buffers]
        self.shapes = [scratch[b][k][n].shape[1:] for b, k, n in names]
        was_training = model.training  # tracing runs the model in eval mode (no dropout)
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # TorchScript's deprecation notice and its tracer's notes on constant sizes
            self.encode = torch.jit.freeze(torch.jit.trace(
                _Method(model, StructuredTransformer.encode).eval(), (memory[..., :model.left_width],), check_trace=False))
            # decode(right_in, memory, cache, at), as model.decode, with the cache from new_cache()
            self.decode = torch.jit.freeze(torch.jit.trace(
                _Method(model, lambda m, r, mem, bufs, a: _decode_window(m, r, mem, bufs, a, names)).eval(),
                (right_in, memory, self.new_cache(1), at), check_trace=False))
        model.train(was_training)

    def new_cache(self, batch: int) -> list[Tensor]:
        return [torch.zeros(batch, *shape, device=self.device, dtype=self.dtype) for shape in self.shapes]


class IncrementalFollower:
    """Step-by-step generation with cached keys/values. The context is a sliding window of `cfg.context`
    steps: when it is full, the cache is rebuilt from its last `keep` steps (one batched pass; by default the
    config's `window_keep_steps`, three quarters of the window: the fewer it keeps, the more context the
    re-primed step loses), so the model always
    runs at the positions it was trained on and the cost per step stays bounded.

    `plan(first, end) -> (B, <= end - first, 6)`: the leader's planned (normalised) poses of those steps, when
    they are known ahead (the DMP leader's are). The encoder then runs once per window over the plan, in one
    batched pass, instead of once per step: the encoder is causal, so its states are the same, and a step
    costs the decoder alone. Call `replanned()` when the plan changes from the current step on; `step`'s
    left pose must be the plan's."""

    def __init__(self, model: StructuredTransformer, plan: Callable[[int, int], Tensor] | None = None,
                 frozen: bool = True, keep: int | None = None):
        self.model, self.context, self.plan = model, model.cfg.context, plan
        self.keep = model.cfg.window_keep_steps if keep is None else keep
        if not 1 <= self.keep < self.context:
            raise ValueError(f"keep={self.keep}: a sliding window keeps 1 to {self.context - 1} of its {self.context} steps")
        # with a plan, the window runs traced and frozen (FrozenWindow), unless the model is training (dropout);
        # frozen=False keeps it eager (the latency benchmark's baseline)
        self.frozen = frozen_window(model) if frozen and plan is not None and not model.training else None

    def reset(self, right_init: Tensor) -> None:
        self.left_hist, self.right_hist = [], [right_init]  # right_hist[t] = right pose before step t
        self.cache, self.start, self.memory = self.new_cache(), 0, None
        self.window_positions = torch.arange(self.context, device=right_init.device)

    def new_cache(self) -> dict | list[Tensor]:
        return {} if self.frozen is None else self.frozen.new_cache(len(self.right_hist[0]))

    def replanned(self) -> None:
        self.memory = None  # the window's encoder states are recomputed from the new plan at the next step

    def window_memory(self) -> Tensor:
        """The encoder states of the window, from the plan."""
        if self.memory is None:
            encode = self.model.encode if self.frozen is None else self.frozen.encode
            self.memory = encode(self.plan(self.start, self.start + self.context))
        return self.memory

    def step(self, left_t: Tensor) -> Tensor:
        self.left_hist.append(left_t)
        n = len(self.left_hist) - self.start
        if n > self.context:  # slide: re-prime on the last `keep` steps
            self.start = len(self.left_hist) - self.keep
            self.cache, self.memory = self.new_cache(), None
            right_in = torch.stack(self.right_hist[self.start:len(self.left_hist)], 1)
            out = self.run(torch.stack(self.left_hist[self.start:], 1), right_in, 0)[:, -1]
        else:
            out = self.run(left_t[:, None], self.right_hist[-1][:, None], n - 1)[:, 0]
        self.right_hist.append(out)
        return out

    def run(self, left: Tensor, right_in: Tensor, position: int) -> Tensor:
        """The model on T new steps from window position `position`, continuing the cache."""
        if self.plan is None:
            return self.model(left, right_in, self.cache, start=position)
        at = self.window_positions[position:position + right_in.shape[1]]
        decode = self.model.decode if self.frozen is None else self.frozen.decode
        return decode(right_in, self.window_memory(), self.cache, at)
