"""The Structured-Transformer (Liu et al., sec. IV-D): the follower network, all causal so that inference is
incremental (inference.py).

  left (T, 6) --per-feature embeddings (6 x 35) + positions [+ the leader's clock]--> encoder (N causal blocks)
  right shifted right by one step (the pose before the window first) --embeddings--> decoder blocks:
      masked self-attention over the right history
      graph fusion: per time step a 12-node graph, nodes = the 6 per-feature slots of the encoder state
                    (left) and of the decoder state (right), edges left_i -> right_j, one GCN layer, then a
                    feed-forward network over all nodes gives the graph embedding
      attention with Q = K = V = the graph embedding (causal), then a feed-forward block
  -> linear head -> next right pose.                      (use_graph=False: vanilla encoder-decoder attention)

token_layout="per_feature" keeps the six pose features apart up to the graph: every linear map is
block-diagonal over the six 35-wide slots (`SlotLinear`), layer norms are per slot, and attention has one head
per feature, so slot i *is* feature i in every block. Features meet only in the graph, whose edges are sparse
(`per_feature_edges`), and in the linear head.

"left" is the leader (the wok), "right" the follower (the spatula). Everything works on mean/std-normalised
poses (normalise.PoseNormaliser). Training: `follower_loss`, teacher forcing with a soft-DTW loss.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..soft_dtw import soft_dtw
from .configuration_structured_transformer import StructuredTransformerConfig
from .features import POSE_DIM


class SlotLinear(nn.Module):
    """One linear map per pose feature: (..., 6 * i) -> (..., 6 * o), block-diagonal (no mixing across features)."""

    def __init__(self, inputs: int, outputs: int):
        super().__init__()
        i, o = inputs // POSE_DIM, outputs // POSE_DIM
        self.weight = nn.Parameter(torch.empty(POSE_DIM, i, o).uniform_(-i**-0.5, i**-0.5))  # nn.Linear's init
        self.bias = nn.Parameter(torch.empty(POSE_DIM, o).uniform_(-i**-0.5, i**-0.5))

    def forward(self, x: Tensor) -> Tensor:
        return (torch.einsum("...gi,gio->...go", x.unflatten(-1, (POSE_DIM, -1)), self.weight) + self.bias).flatten(-2)


class SlotNorm(nn.LayerNorm):
    """Layer norm over each feature's slot: (..., 6 * slot)."""

    def __init__(self, hidden: int):
        super().__init__(hidden // POSE_DIM)

    def forward(self, x: Tensor) -> Tensor:
        return super().forward(x.unflatten(-1, (POSE_DIM, -1))).flatten(-2)


def dense(layer: nn.Module, x: Tensor) -> Tensor:
    """A linear layer applied functionally (see FeedForward), or a SlotLinear."""
    return F.linear(x, layer.weight, layer.bias) if isinstance(layer, nn.Linear) else layer(x)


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

    def __init__(self, hidden: int, heads: int, dropout: float, window: int, per_feature: bool = False):
        super().__init__()
        heads = POSE_DIM if per_feature else heads  # per feature: head i attends over feature i's slot
        self.heads, self.head_dim, self.dropout, self.window = heads, hidden // heads, dropout, window
        self.per_feature = per_feature
        linear = SlotLinear if per_feature else nn.Linear
        self.qkv = linear(hidden, 3 * hidden)
        self.out = linear(hidden, hidden)

    def forward(self, x: Tensor, cache: dict | None = None, at: Steps | None = None) -> Tensor:
        b, t, h = x.shape
        qkv = dense(self.qkv, x)
        if self.per_feature:  # (b, t, feature, [q k v], slot)
            q, k, v = qkv.view(b, t, self.heads, 3, self.head_dim).permute(3, 0, 2, 1, 4)
        else:
            q, k, v = qkv.view(b, t, 3, self.heads, self.head_dim).permute(2, 0, 3, 1, 4)
        dropout = self.dropout if self.training else 0.0
        if cache is None:
            y = F.scaled_dot_product_attention(q, k, v, is_causal=True, dropout_p=dropout)
        else:
            k = write_window(cache, "k", k, at.index, self.window, 2)
            v = write_window(cache, "v", v, at.index, self.window, 2)
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=at.mask, dropout_p=dropout)
        return dense(self.out, y.transpose(1, 2).reshape(b, t, h))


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
    """Linear, GELU, Linear, Dropout (per feature: SlotLinear). Applied functionally: a follower step is some
    hundred tiny ops at batch 1, so the per-module call overhead is a sizeable share of it
    (benchmarks/follower_latency.py)."""

    def __init__(self, hidden: int, inner: int, dropout: float, out: int | None = None, per_feature: bool = False):
        linear = SlotLinear if per_feature else nn.Linear
        super().__init__(linear(hidden, inner), nn.GELU(), linear(inner, out or hidden), nn.Dropout(dropout))

    def forward(self, x: Tensor) -> Tensor:
        first, _, second, drop = self
        x = dense(second, F.gelu(dense(first, x)))
        return F.dropout(x, drop.p, training=True) if self.training else x


def layer_norm(cfg: StructuredTransformerConfig) -> nn.LayerNorm:
    return SlotNorm(cfg.hidden_dim) if cfg.token_layout == "per_feature" else nn.LayerNorm(cfg.hidden_dim)


class EncoderBlock(nn.Module):
    def __init__(self, cfg: StructuredTransformerConfig):
        super().__init__()
        h, per_feature = cfg.hidden_dim, cfg.token_layout == "per_feature"
        self.ln1, self.ln2 = layer_norm(cfg), layer_norm(cfg)
        self.attn = CausalAttention(h, cfg.n_heads, cfg.dropout, cfg.context, per_feature)
        self.ffn = FeedForward(h, cfg.feedforward_dim, cfg.dropout, per_feature=per_feature)
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, x: Tensor, cache: dict | None = None, at: Steps | None = None) -> Tensor:
        x = x + self.drop(self.attn(self.ln1(x), cache, at))
        return x + self.ffn(self.ln2(x))


ROTATION = (3, 4, 5)  # roll, pitch, yaw in the pose vector


def per_feature_edges() -> torch.Tensor:
    """(6, 6) left_i -> right_j edges of the per-feature graph, from the kinematics of a tool held relative to
    another (p_r = p_l + R_l p_local, R_r = R_l R_local): each right feature reads the same left feature and
    the left rotation. 21 of the 36 pairs."""
    edges = torch.eye(POSE_DIM)
    edges[list(ROTATION), :] = 1.0
    return edges


class GraphFusion(nn.Module):
    """One GCN layer over the 12-node left/right feature graph of each time step, then a graph embedding.
    Mixed layout: every left_i <-> right_j edge, and the read-out mixes all nodes. Per feature: the sparse
    `per_feature_edges`, and feature j's read-out reads nodes left_j and right_j only."""

    def __init__(self, hidden: int, dropout: float, per_feature: bool = False):
        super().__init__()
        slot = hidden // POSE_DIM
        adjacency = torch.eye(2 * POSE_DIM)
        edges = per_feature_edges() if per_feature else torch.ones(POSE_DIM, POSE_DIM)
        adjacency[:POSE_DIM, POSE_DIM:], adjacency[POSE_DIM:, :POSE_DIM] = edges, edges.T  # undirected, self-loops
        degree = adjacency.sum(1).rsqrt()
        self.register_buffer("norm_adjacency", degree[:, None] * adjacency * degree[None], persistent=False)
        self.per_feature = per_feature
        self.gcn = nn.Linear(slot, slot)
        self.readout = FeedForward(2 * hidden, hidden, dropout, out=hidden, per_feature=per_feature)

    def forward(self, left: Tensor, right: Tensor) -> Tensor:
        nodes = torch.cat([left.unflatten(-1, (POSE_DIM, -1)), right.unflatten(-1, (POSE_DIM, -1))], -2)
        nodes = F.gelu(self.norm_adjacency @ self.gcn(nodes))  # (..., 12, slot)
        if self.per_feature:  # (..., [left, right], 6, slot) -> (..., 6, [left_j, right_j] * slot)
            nodes = nodes.unflatten(-2, (2, POSE_DIM)).transpose(-3, -2)
        return self.readout(nodes.flatten(-3 if self.per_feature else -2))


class DecoderBlock(nn.Module):
    def __init__(self, cfg: StructuredTransformerConfig):
        super().__init__()
        h, per_feature = cfg.hidden_dim, cfg.token_layout == "per_feature"
        self.ln1, self.ln2, self.ln3 = layer_norm(cfg), layer_norm(cfg), layer_norm(cfg)
        self.self_attn = CausalAttention(h, cfg.n_heads, cfg.dropout, cfg.context, per_feature)
        self.graph = GraphFusion(h, cfg.dropout, per_feature) if cfg.use_graph else None
        self.cross = CausalAttention(h, cfg.n_heads, cfg.dropout, cfg.context, per_feature) if cfg.use_graph else \
            nn.MultiheadAttention(h, cfg.n_heads, dropout=cfg.dropout, batch_first=True)
        self.ffn = FeedForward(h, cfg.feedforward_dim, cfg.dropout, per_feature=per_feature)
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
        # the leader's clock (cfg.phase_input; features.leader_clock), read after the left pose's 6 channels and
        # added to the encoder's input as the positions are
        self.clock_embed = nn.Linear(cfg.clock_dim, h) if cfg.clock_dim else None
        self.encoder = nn.ModuleList(EncoderBlock(cfg) for _ in range(cfg.n_encoder_layers))
        self.decoder = nn.ModuleList(DecoderBlock(cfg) for _ in range(cfg.n_decoder_layers))
        self.ln_enc, self.ln_dec = layer_norm(cfg), layer_norm(cfg)
        self.head = nn.Linear(h, POSE_DIM)
        # one row per window position, looked up per step instead of recomputed: the position encodings, and
        # the additive causal masks (0 on the position itself and earlier slots, -inf after)
        self.register_buffer("position_table", sinusoidal(torch.arange(cfg.context), h), persistent=False)
        later = torch.ones(cfg.context, cfg.context, dtype=torch.bool).triu(1)
        self.register_buffer("window_mask", torch.zeros(cfg.context, cfg.context).masked_fill(later, float("-inf")),
                             persistent=False)

    def steps(self, index: Tensor) -> Steps:
        return Steps(index, self.window_mask[index])

    def positions(self, length: int, at: Tensor | None) -> Tensor:
        """Position encodings of window positions `at` (cached steps) or 0..length-1."""
        if at is not None:
            return self.position_table[at]
        if length <= len(self.position_table):
            return self.position_table[:length]
        return sinusoidal(torch.arange(length, device=self.position_table.device), self.cfg.hidden_dim)

    @property
    def left_width(self) -> int:
        """Channels of the left input: the 6-D pose, then the leader's clock when the follower reads it."""
        return POSE_DIM + self.cfg.clock_dim

    def encode(self, left: Tensor, cache: dict | None = None, at: Tensor | None = None) -> Tensor:
        """(B, T, left_width) normalised left poses [and clock] -> (B, T, h) encoder states (causal: state t sees
        left <= t). With `cache`, the T steps are at window positions `at` and continue the cached ones."""
        if left.shape[-1] != self.left_width:
            raise ValueError(f"the follower reads {self.left_width} left channels (the wok's pose"
                             f"{' and the leader clock' if self.clock_embed is not None else ''}), got {left.shape[-1]}")
        x = self.left_embed(left[..., :POSE_DIM]) + self.positions(left.shape[1], at)
        if self.clock_embed is not None:
            x = x + self.clock_embed(left[..., POSE_DIM:])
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
        """left: (B, T, left_width), right_in: (B, T, 6) normalised; right_in[:, t] is the right pose before step t.
        Returns the predicted right poses (B, T, 6). With `cache`, T new steps continue the cached ones from
        window position `start`."""
        if cache is None:
            return self.decode(right_in, self.encode(left), None)
        at = torch.arange(start, start + left.shape[1], device=left.device)
        memory = write_window(cache, "memory", self.encode(left, cache, at), at, self.cfg.context, 1)
        return self.decode(right_in, memory, cache, at)

    @torch.no_grad()
    def rollout(self, left: Tensor, right_init: Tensor) -> Tensor:
        """Fully auto-regressive generation: (B, T, left_width) left, (B, 6) right before t=0 -> (B, T, 6) right.
        Runs the incremental engine (inference.IncrementalFollower), as the policy does."""
        from .inference import IncrementalFollower

        follower = IncrementalFollower(self, plan=lambda first, end: left[:, first:end])
        follower.reset(right_init)
        return torch.stack([follower.step(left[:, t]) for t in range(left.shape[1])], 1)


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
