"""The decoupled stir-fry policy: a DMP leader for the wok and the Structured-Transformer for the spatula.

Structured-Transformer (Liu et al., sec. IV-D), all causal so that inference is incremental:

  left (T, 6) --per-feature embeddings (6 x 35) + positions--> encoder (N causal self-attention blocks)
  right shifted right by one step (the pose before the window first) --embeddings--> decoder blocks:
      masked self-attention over the right history
      graph fusion: per time step a 12-node graph, nodes = the 6 per-feature slots of the encoder state
                    (left) and of the decoder state (right), edges left_i -> right_j, one GCN layer, then a
                    feed-forward network over all nodes gives the graph embedding
      attention with Q = K = V = the graph embedding (causal), then a feed-forward block
  -> linear head -> next right pose.                      (use_graph=False: vanilla encoder-decoder attention)

Everything works on mean/std-normalised poses (LeRobot's processor normalises `observation.state` and
`action` with the dataset stats; the policy keeps a copy of the action stats to normalise the leader's plan).
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lerobot.policies.pretrained import PreTrainedPolicy

from ..dmp import CycleAdjustment, StirFryLeader
from ..feedback import PushController, cycle_windows
from ..soft_dtw import soft_dtw
from ..vision import DisplacementTracker
from .configuration_structured_transformer import POSE_DIM, StructuredTransformerConfig

ACTION = "action"
STATE = "observation.state"
IMAGE = "observation.images.top"


# ------------------------------------------------------------------------------------------ the network
class FeatureEmbedding(nn.Module):
    """One linear embedding per pose feature (x, y, z, roll, pitch, yaw), concatenated: (..., 6) -> (..., h)."""

    def __init__(self, hidden: int):
        super().__init__()
        self.weight = nn.Parameter(torch.randn(POSE_DIM, hidden // POSE_DIM) * 0.5)
        self.bias = nn.Parameter(torch.zeros(POSE_DIM, hidden // POSE_DIM))

    def forward(self, x: Tensor) -> Tensor:
        return (x[..., None] * self.weight + self.bias).flatten(-2)


def sinusoidal(positions: Tensor, dim: int) -> Tensor:
    freq = torch.exp(torch.arange(0, dim, 2, device=positions.device) * (-math.log(10000.0) / dim))
    angles = positions[:, None].float() * freq
    return torch.stack([angles.sin(), angles.cos()], -1).flatten(-2)[:, :dim]


class Steps(NamedTuple):
    """The window positions of the steps a cached call runs (`index`) and their rows of the window's additive
    causal mask (`mask`), looked up once per call (StructuredTransformer.steps) rather than in every attention."""

    index: Tensor
    mask: Tensor


class CausalAttention(nn.Module):
    """Multi-head causal attention. Incremental decoding passes `cache` (a dict) and `at`, the window steps
    of the new inputs: their keys/values join the window's in the cache (`write_window`)."""

    def __init__(self, hidden: int, heads: int, dropout: float, window: int):
        super().__init__()
        self.heads, self.head_dim, self.dropout, self.window = heads, hidden // heads, dropout, window
        self.qkv = nn.Linear(hidden, 3 * hidden)
        self.out = nn.Linear(hidden, hidden)

    def forward(self, x: Tensor, cache: dict | None = None, at: Steps | None = None) -> Tensor:
        b, t, h = x.shape
        qkv = F.linear(x, self.qkv.weight, self.qkv.bias)  # functional: see FeedForward
        q, k, v = qkv.view(b, t, 3, self.heads, self.head_dim).permute(2, 0, 3, 1, 4)
        dropout = self.dropout if self.training else 0.0
        if cache is None:
            y = F.scaled_dot_product_attention(q, k, v, is_causal=True, dropout_p=dropout)
        else:
            k = write_window(cache, "k", k, at.index, self.window, 2)
            v = write_window(cache, "v", v, at.index, self.window, 2)
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=at.mask, dropout_p=dropout)
        return F.linear(y.transpose(1, 2).reshape(b, t, h), self.out.weight, self.out.bias)


def write_window(cache: dict, key: str, new: Tensor, at: Tensor, window: int, dim: int) -> Tensor:
    """The window's buffer `cache[key]` (`window` steps along `dim`) with the new steps written in place at
    positions `at`: no per-step concatenation, no growth (the follower's window never exceeds `window` steps),
    and the same shapes every step. Slots not written yet are masked by the caller."""
    if key not in cache:
        shape = list(new.shape)
        shape[dim] = window
        cache[key] = new.new_zeros(shape)
    return cache[key].index_copy_(dim, at, new)


class FeedForward(nn.Sequential):
    """Linear, GELU, Linear, Dropout. Applied functionally: a follower step is some hundred tiny ops at batch
    1, so the per-module call overhead is a sizeable share of it (benchmarks/follower_latency.py)."""

    def __init__(self, hidden: int, inner: int, dropout: float, out: int | None = None):
        super().__init__(nn.Linear(hidden, inner), nn.GELU(), nn.Linear(inner, out or hidden), nn.Dropout(dropout))

    def forward(self, x: Tensor) -> Tensor:
        first, _, second, drop = self
        x = F.linear(F.gelu(F.linear(x, first.weight, first.bias)), second.weight, second.bias)
        return F.dropout(x, drop.p, training=True) if self.training else x


class EncoderBlock(nn.Module):
    def __init__(self, cfg: StructuredTransformerConfig):
        super().__init__()
        h = cfg.hidden_dim
        self.ln1, self.ln2 = nn.LayerNorm(h), nn.LayerNorm(h)
        self.attn = CausalAttention(h, cfg.n_heads, cfg.dropout, cfg.context)
        self.ffn = FeedForward(h, cfg.feedforward_dim, cfg.dropout)
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, x: Tensor, cache: dict | None = None, at: Steps | None = None) -> Tensor:
        x = x + self.drop(self.attn(self.ln1(x), cache, at))
        return x + self.ffn(self.ln2(x))


class GraphFusion(nn.Module):
    """One GCN layer over the 12-node left/right feature graph of each time step, then a graph embedding."""

    def __init__(self, hidden: int, dropout: float):
        super().__init__()
        slot = hidden // POSE_DIM
        adjacency = torch.eye(2 * POSE_DIM)
        adjacency[:POSE_DIM, POSE_DIM:] = adjacency[POSE_DIM:, :POSE_DIM] = 1.0  # left_i <-> right_j, self-loops
        degree = adjacency.sum(1).rsqrt()
        self.register_buffer("norm_adjacency", degree[:, None] * adjacency * degree[None], persistent=False)
        self.gcn = nn.Linear(slot, slot)
        self.readout = FeedForward(2 * hidden, hidden, dropout, out=hidden)

    def forward(self, left: Tensor, right: Tensor) -> Tensor:
        nodes = torch.cat([left.unflatten(-1, (POSE_DIM, -1)), right.unflatten(-1, (POSE_DIM, -1))], -2)
        nodes = F.gelu(self.norm_adjacency @ self.gcn(nodes))  # (..., 12, slot)
        return self.readout(nodes.flatten(-2))


class DecoderBlock(nn.Module):
    def __init__(self, cfg: StructuredTransformerConfig):
        super().__init__()
        h = cfg.hidden_dim
        self.ln1, self.ln2, self.ln3 = nn.LayerNorm(h), nn.LayerNorm(h), nn.LayerNorm(h)
        self.self_attn = CausalAttention(h, cfg.n_heads, cfg.dropout, cfg.context)
        self.graph = GraphFusion(h, cfg.dropout) if cfg.use_graph else None
        self.cross = CausalAttention(h, cfg.n_heads, cfg.dropout, cfg.context) if cfg.use_graph else \
            nn.MultiheadAttention(h, cfg.n_heads, dropout=cfg.dropout, batch_first=True)
        self.ffn = FeedForward(h, cfg.feedforward_dim, cfg.dropout)
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, y: Tensor, memory: Tensor, cache: dict | None = None, at: Steps | None = None) -> Tensor:
        """memory: the encoder states aligned with y's steps (graph), or (vanilla) of the same steps without
        cache and of the whole window with it."""
        y = y + self.drop(self.self_attn(self.ln1(y), None if cache is None else cache.setdefault("self", {}), at))
        if self.graph is not None:
            g = self.graph(memory, self.ln2(y))
            y = y + self.drop(self.cross(g, None if cache is None else cache.setdefault("cross", {}), at))
        else:  # vanilla: queries from the decoder, keys/values from the (causal) encoder states so far
            steps = torch.arange(y.shape[1], device=y.device) if at is None else at.index
            hidden = torch.arange(memory.shape[1], device=y.device) > steps[:, None]  # later encoder states
            y = y + self.drop(self.cross(self.ln2(y), memory, memory, attn_mask=hidden, need_weights=False)[0])
        return y + self.ffn(self.ln3(y))


class StructuredTransformer(nn.Module):
    def __init__(self, cfg: StructuredTransformerConfig):
        super().__init__()
        self.cfg = cfg
        h = cfg.hidden_dim
        self.left_embed, self.right_embed = FeatureEmbedding(h), FeatureEmbedding(h)
        self.encoder = nn.ModuleList(EncoderBlock(cfg) for _ in range(cfg.n_encoder_layers))
        self.decoder = nn.ModuleList(DecoderBlock(cfg) for _ in range(cfg.n_decoder_layers))
        self.ln_enc, self.ln_dec = nn.LayerNorm(h), nn.LayerNorm(h)
        self.head = nn.Linear(h, POSE_DIM)
        # one row per window position, looked up per step instead of recomputed: the position encodings, and
        # the additive causal masks (0 on the position itself and earlier slots, -inf after)
        self.register_buffer("position_table", sinusoidal(torch.arange(cfg.context), h), persistent=False)
        later = torch.ones(cfg.context, cfg.context, dtype=torch.bool).triu(1)
        self.register_buffer("window_mask", torch.zeros(cfg.context, cfg.context).masked_fill(later, float("-inf")),
                             persistent=False)
        self.__dict__["_frozen"] = None

    def steps(self, index: Tensor) -> Steps:
        return Steps(index, self.window_mask[index])

    def positions(self, length: int, at: Tensor | None) -> Tensor:
        """Position encodings of window positions `at` (cached steps) or 0..length-1."""
        if at is not None:
            return self.position_table[at]
        if length <= len(self.position_table):
            return self.position_table[:length]
        return sinusoidal(torch.arange(length, device=self.position_table.device), self.cfg.hidden_dim)

    def encode(self, left: Tensor, cache: dict | None = None, at: Tensor | None = None) -> Tensor:
        """(B, T, 6) normalised left poses -> (B, T, h) encoder states (causal: state t sees left <= t).
        With `cache`, the T steps are at window positions `at` and continue the cached ones."""
        x = self.left_embed(left) + self.positions(left.shape[1], at)
        steps = None if at is None else self.steps(at)
        for i, block in enumerate(self.encoder):
            x = block(x, None if cache is None else cache.setdefault(f"enc{i}", {}), steps)
        return self.ln_enc(x)

    def decode(self, right_in: Tensor, memory: Tensor, cache: dict | None = None, at: Tensor | None = None) -> Tensor:
        """right_in (B, T, 6), right_in[:, t] the right pose before step t -> the predicted right poses (B, T, 6).
        memory: the encoder states of the same T steps, or with `cache` of the window (B, >= at[-1] + 1, h)."""
        y = self.right_embed(right_in) + self.positions(right_in.shape[1], at)
        steps = None if at is None else self.steps(at)
        if at is not None and self.cfg.use_graph:
            memory = memory.index_select(1, at)  # the graph reads each step's own encoder state: gathered once
        for i, block in enumerate(self.decoder):
            y = block(y, memory, None if cache is None else cache.setdefault(f"dec{i}", {}), steps)
        return self.head(self.ln_dec(y))

    def forward(self, left: Tensor, right_in: Tensor, cache: dict | None = None, start: int = 0) -> Tensor:
        """left, right_in: (B, T, 6) normalised; right_in[:, t] is the right pose before step t.
        Returns the predicted right poses (B, T, 6). With `cache`, T new steps continue the cached ones from
        window position `start`."""
        if cache is None:
            return self.decode(right_in, self.encode(left), None)
        at = torch.arange(start, start + left.shape[1], device=left.device)
        memory = write_window(cache, "memory", self.encode(left, cache, at), at, self.cfg.context, 1)
        return self.decode(right_in, memory, cache, at)

    def frozen(self) -> "FrozenWindow":
        """encode() and decode() of the follower's window, traced and frozen for this model's current weights."""
        key = (tuple(p._version for p in self.parameters()), self.head.weight.device, self.head.weight.dtype)
        if self._frozen is None or self._frozen.key != key:
            self.__dict__["_frozen"] = FrozenWindow(self, key)  # not a submodule: no state_dict entry
        return self._frozen

    @torch.no_grad()
    def rollout(self, left: Tensor, right_init: Tensor) -> Tensor:
        """Fully auto-regressive generation: (B, T, 6) left, (B, 6) right before t=0 -> (B, T, 6) right."""
        follower = IncrementalFollower(self, plan=lambda first, end: left[:, first:end])
        follower.reset(right_init)
        return torch.stack([follower.step(left[:, t]) for t in range(left.shape[1])], 1)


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
    TorchScript (in 0.3 s): a step is some hundred tiny ops at batch 1, which the interpreter runs about 1.6x
    faster than Python does, with the same outputs (benchmarks/follower_latency.py). torch.compile gives as much
    after a minute of compiling per process. TorchScript is deprecated, but it is in every torch lerobot 0.6
    allows (< 2.12). The window cache is a flat list of buffers (`new_cache`); the traced shapes are dynamic in
    batch and length."""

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
                _Method(model, StructuredTransformer.encode).eval(), (memory[..., :POSE_DIM],), check_trace=False))
            # decode(right_in, memory, cache, at), as model.decode, with the cache from new_cache()
            self.decode = torch.jit.freeze(torch.jit.trace(
                _Method(model, lambda m, r, mem, bufs, a: _decode_window(m, r, mem, bufs, a, names)).eval(),
                (right_in, memory, self.new_cache(1), at), check_trace=False))
        model.train(was_training)

    def new_cache(self, batch: int) -> list[Tensor]:
        return [torch.zeros(batch, *shape, device=self.device, dtype=self.dtype) for shape in self.shapes]


class IncrementalFollower:
    """Step-by-step generation with cached keys/values. The context is a sliding window of `cfg.context`
    steps: when it is full, the cache is rebuilt from the last half window (one batched pass), so the model
    always runs at the positions it was trained on and the cost per step stays bounded.

    `plan(first, end) -> (B, <= end - first, 6)`: the leader's planned (normalised) poses of those steps, when
    they are known ahead (the DMP leader's are). The encoder then runs once per window over the plan, in one
    batched pass, instead of once per step: the encoder is causal, so its states are the same, and a step
    costs the decoder alone. Call `replanned()` when the plan changes from the current step on; `step`'s
    left pose must be the plan's."""

    def __init__(self, model: StructuredTransformer, plan: Callable[[int, int], Tensor] | None = None,
                 frozen: bool = True):
        self.model, self.context, self.plan = model, model.cfg.context, plan
        # with a plan, the window runs traced and frozen (FrozenWindow), unless the model is training (dropout);
        # frozen=False keeps it eager (the latency benchmark's baseline)
        self.frozen = model.frozen() if frozen and plan is not None and not model.training else None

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
        if n > self.context:  # slide: re-prime on the last half window
            self.start = len(self.left_hist) - self.context // 2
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


def follower_loss(model: nn.Module, left: Tensor, right: Tensor, right_before: Tensor, gamma: float,
                  mse_weight: float = 0.0, teacher_noise: float = 0.0) -> tuple[Tensor, dict]:
    """Teacher forcing: the decoder reads the true right history shifted by one step (noised, see config)."""
    right_in = torch.cat([right_before[:, None], right[:, :-1]], 1)
    if teacher_noise > 0 and model.training:
        right_in = right_in + teacher_noise * torch.randn_like(right_in)
    pred = model(left, right_in)
    dtw = soft_dtw(pred, right, gamma).mean() / left.shape[1]
    mse = F.mse_loss(pred, right)
    return dtw + mse_weight * mse, {"soft_dtw": dtw.item(), "mse": mse.item()}


# ------------------------------------------------------------------------------------------ the policy
class StructuredTransformerPolicy(PreTrainedPolicy):
    """`select_action` returns [left from the DMP plan | right from the follower, raised by
    `spatula_clearance`] (normalised; LeRobot's post-processor unnormalises). The leader and the closed loop's
    displacement target are learned from the training data when the policy is built with `dataset_meta`
    (lerobot-train) and kept in buffers, so `from_pretrained` restores them exactly. `feedback_log` holds, per
    env of the batch, one record per feedback round of the current episode."""

    config_class = StructuredTransformerConfig
    name = "structured_transformer"

    def __init__(self, config: StructuredTransformerConfig, dataset_stats: dict | None = None,
                 dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.model = StructuredTransformer(config)
        self._leader: StirFryLeader | None = None  # built from the buffers on first use
        n = config.dmp_basis
        for name, shape in dict(dmp_weights=(3, POSE_DIM, n), dmp_y0=(3, POSE_DIM), dmp_goal=(3, POSE_DIM),
                                dmp_meta=(7,), dmp_points=(4, POSE_DIM), action_mean=(2 * POSE_DIM,),
                                action_std=(2 * POSE_DIM,), state_mean=(2 * POSE_DIM,), state_std=(2 * POSE_DIM,),
                                leader_fitted=(1,), displacement_target=(2,)).items():
            self.register_buffer(name, torch.zeros(shape, dtype=torch.float64))
        for key, prefix in ((ACTION, "action"), (STATE, "state")):
            if dataset_stats is not None and key in dataset_stats:
                for stat in ("mean", "std"):
                    getattr(self, f"{prefix}_{stat}").copy_(torch.as_tensor(np.asarray(dataset_stats[key][stat]),
                                                                            dtype=torch.float64))
        if dataset_meta is not None and getattr(dataset_meta, "root", None) is not None:
            self.fit_leader(Path(dataset_meta.root), dataset_meta.fps)
            if config.feedback:
                self.fit_target(Path(dataset_meta.root), dataset_meta.repo_id)
        self.reset()

    # ---- leader and target
    def fit_leader(self, root: Path, fps: int) -> None:
        from .leader_data import load_wok_demonstrations

        trajectories, phases = load_wok_demonstrations(root, self.config.train_split_only)
        self.set_leader(StirFryLeader.fit(trajectories, phases, 1.0 / fps, self.config.dmp_basis))

    def fit_target(self, root: Path, repo_id: str) -> None:
        from .leader_data import demonstration_targets

        self.set_target(*demonstration_targets(root, repo_id, self.config.train_split_only))

    def set_target(self, vision: float, simulator: float) -> None:
        """The closed loop's target (vision measure) and the same demonstrations' privileged delta."""
        self.displacement_target.copy_(torch.tensor([vision, simulator], dtype=torch.float64))

    def set_leader(self, leader: StirFryLeader) -> None:
        arrays = leader.to_arrays()
        for key in ("weights", "y0", "goal", "meta", "points"):
            getattr(self, f"dmp_{key}").copy_(torch.as_tensor(arrays[key], dtype=torch.float64))
        self.leader_fitted.fill_(1.0)
        self._leader = None

    @property
    def leader(self) -> StirFryLeader:
        if self.leader_fitted.item() != 1.0:
            raise RuntimeError("this structured_transformer has no fitted leader: train it with lerobot-train on a "
                               "stirfry dataset (with the `phase` feature), or call set_leader()")
        if self._leader is None:
            self._leader = StirFryLeader.from_arrays({k: getattr(self, f"dmp_{k}").cpu().numpy()
                                                      for k in ("weights", "y0", "goal", "meta", "points")})
        return self._leader

    def normalise(self, poses: Tensor, arm: slice) -> Tensor:
        return (poses - self.action_mean[arm]) / self.action_std[arm].clamp_min(1e-8)

    def unnormalise(self, poses: Tensor, arm: slice) -> Tensor:
        return poses * self.action_std[arm].clamp_min(1e-8) + self.action_mean[arm]

    # ---- LeRobot API
    def get_optim_params(self):
        return self.model.parameters()

    def reset(self):
        self._loops, self._t, self._follower, self._lift = None, 0, None, None
        self.feedback_log: list[list[dict]] = []

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        actions = batch[ACTION]  # (B, context + 1, 12), normalised; index 0 is a_{t-1}
        if actions.ndim != 3 or actions.shape[-1] != 2 * POSE_DIM:
            raise ValueError(f"expected action windows (B, {self.config.context + 1}, 12), got {tuple(actions.shape)}")
        left, right = actions[:, 1:, :POSE_DIM], actions[:, 1:, POSE_DIM:]
        cfg = self.config
        return follower_loss(self.model, left, right, actions[:, 0, POSE_DIM:], cfg.soft_dtw_gamma, cfg.mse_weight,
                             cfg.teacher_noise)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor]) -> Tensor:
        return self.select_action(batch)[:, None]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor]) -> Tensor:
        self.eval()
        state = batch[STATE]
        left_arm, right_arm = slice(0, POSE_DIM), slice(POSE_DIM, 2 * POSE_DIM)
        dtype = self.model.head.weight.dtype
        if self._loops is None:
            observed = self.unnormalise_state(state)
            self._loops = [LeaderLoop(self, o[left_arm].cpu().numpy()) for o in observed]
            self.feedback_log = [loop.log for loop in self._loops]
            self._follower = IncrementalFollower(self.model, plan=self.planned_left)
            self._follower.reset(self.normalise(observed[:, right_arm], right_arm).to(dtype))
            # spatula_clearance in normalised units, added to every commanded spatula pose of the episode
            self._lift = torch.zeros(POSE_DIM, dtype=dtype, device=self.action_mean.device)
            self._lift[2] = self.config.spatula_clearance / self.action_std[POSE_DIM + 2].clamp_min(1e-8)
        if self.config.feedback:
            if IMAGE not in batch:
                raise ValueError(f"the closed loop measures `{IMAGE}`, which this batch lacks; give the env's top "
                                 "camera, or run open loop with --policy.feedback=false")
            frames = (batch[IMAGE].permute(0, 2, 3, 1) * 255).round().clamp(0, 255).to(torch.uint8).cpu().numpy()
            if any([loop.observe(self._t, frame) for loop, frame in zip(self._loops, frames)]):  # every loop observes
                self._follower.replanned()
        left = self.planned_left(self._t, self._t + 1)[:, 0]
        right = self._follower.step(left)
        self._t += 1
        return torch.cat([left, right + self._lift], -1).to(state.dtype)

    def planned_left(self, first: int, end: int) -> Tensor:
        """(B, end - first, 6) the leaders' planned wok poses of those steps, normalised as the follower reads them."""
        poses = np.stack([[loop.pose(t) for t in range(first, end)] for loop in self._loops])
        left = self.normalise(torch.as_tensor(poses, device=self.action_mean.device), slice(0, POSE_DIM))
        return left.to(self.model.head.weight.dtype)

    def unnormalise_state(self, state: Tensor) -> Tensor:
        """observation.state arrives mean/std-normalised by the pre-processor; back to world poses."""
        return state.to(torch.float64) * self.state_std.clamp_min(1e-8) + self.state_mean

    def rollout_follower(self, left_poses: np.ndarray, right_init: np.ndarray) -> np.ndarray:
        """World-frame API: (T, 6) wok poses and the spatula pose before t=0 -> (T, 6) generated spatula poses."""
        left_arm, right_arm = slice(0, POSE_DIM), slice(POSE_DIM, 2 * POSE_DIM)
        left = torch.as_tensor(np.asarray(left_poses), dtype=torch.float64, device=self.action_mean.device)
        r0 = torch.as_tensor(np.asarray(right_init), dtype=torch.float64, device=self.action_mean.device)
        self.eval()
        dtype = self.model.head.weight.dtype
        out = self.model.rollout(self.normalise(left, left_arm)[None].to(dtype), self.normalise(r0, right_arm)[None].to(dtype))
        return self.unnormalise(out[0].to(torch.float64), right_arm).cpu().numpy()


class LeaderLoop:
    """One env's leader during an episode: the DMP plan and, with feedback, its closed loop.

    Cycle k is scored over its window (feedback.cycle_windows), which ends 0.4 cycle into cycle k + 1; the
    earliest boundary after that is the start of cycle k + 2, where the remaining cycles are replanned with the
    new push. The first cycle run with a push settles and is not scored, so a round takes three cycles (the
    first scores cycle 2, at the start of cycle 4); while the push holds, each cycle boundary runs a round that
    averages every cycle scored with it."""

    def __init__(self, policy: StructuredTransformerPolicy, start: np.ndarray):
        cfg = policy.config
        self.leader, self.start, self.cycles = policy.leader, start, cfg.plan_cycles
        self.schedule = [CycleAdjustment(push=cfg.initial_push if cfg.feedback else 0.0)] * self.cycles
        self.plan, _, self.cycle = self.leader.rollout(self.cycles, self.schedule, start=start)
        self.windows = cycle_windows(self.cycle)
        self.frame_every = max(1, round(1.0 / (self.leader.dt * cfg.feedback_hz)))
        self.seen = np.full(len(self.plan), np.nan)
        self.tracker = DisplacementTracker()
        self.log: list[dict] = []
        self.scored_from = 2  # first cycle scored with the current push (cycle 1 starts from rest)
        if cfg.feedback:
            target = float(policy.displacement_target[0])
            if target <= 0:
                raise RuntimeError("this structured_transformer has no displacement target: train it with lerobot-train "
                                   "on a stirfry dataset with top-camera video, call set_target(), or set "
                                   "--policy.feedback=false")
            self.controller = PushController(target - cfg.target_margin, cfg.push_sensitivity, cfg.feedback_deadband, cfg.max_push_step,
                                             push=cfg.initial_push, raise_gain=cfg.raise_gain)

    def pose(self, t: int) -> np.ndarray:
        return self.plan[min(t, len(self.plan) - 1)]

    def observe(self, t: int, frame: np.ndarray) -> bool:
        """Measure the frame (every `frame_every` steps) and, at a cycle boundary, run a feedback round.
        True when the round changed the push and the plan from step t on."""
        if t >= len(self.plan):
            return False
        if t % self.frame_every == 0:
            value, flagged = self.tracker.update(frame)
            self.seen[t] = np.nan if flagged else value  # a frame without the wok is not scored
        boundary = t > 0 and self.cycle[t] != self.cycle[t - 1]
        scored = int(self.cycle[t]) - 2
        if not boundary or scored < self.scored_from or scored not in self.windows:
            return False
        # the measure: the mean of the maxima of every cycle scored with the current push, so the rounds after
        # the first one average out the +-0.03 cycle-to-cycle noise instead of chasing it
        maxima = [np.nanmax(w) for w in (self.seen[self.windows[k]] for k in range(self.scored_from, scored + 1))
                  if np.isfinite(w).any()]
        if not maxima:  # no usable frame since the push changed: hold the push, flag it
            self.log.append(dict(step=t, cycle=scored, measured=None, push=self.controller.push, changed=False,
                                 flagged_frames=self.tracker.flagged))
            return False
        measured, before = float(np.mean(maxima)), self.controller.push
        push = self.controller.update(measured)
        self.log.append(dict(step=t, cycle=scored, cycles_averaged=len(maxima), measured=round(measured, 4),
                             target=round(self.controller.target, 4), push=round(push, 4), changed=push != before,
                             flagged_frames=self.tracker.flagged))
        if push == before:
            return False
        first = int(self.cycle[t])  # the cycle starting now
        self.schedule = self.schedule[:first - 1] + [CycleAdjustment(push=push)] * (self.cycles - first + 1)
        self.plan, _, self.cycle = self.leader.rollout(self.cycles, self.schedule, start=self.start)
        self.scored_from = first + 1
        return True
