"""Follower training as in the paper (sec. V-B): windows of the train split, teacher forcing, soft-DTW loss,
Adam with a 5-epoch linear warm-up then cosine decay, and fully auto-regressive validation after every epoch
(nDTW on the validation episodes); the best validation epoch's weights are kept.

Works for any follower network with `forward(left, right_in)` (teacher forcing) and `rollout(left, right_init)`
(auto-regressive): the Structured-Transformer, its no-graph variant and the LSTM baseline.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from .metrics import ndtw
from .normalise import PoseNormaliser
from .structured_transformer.configuration_structured_transformer import StructuredTransformerConfig
from .structured_transformer.features import FOLLOWER, LEADER
from .structured_transformer.network import follower_loss


@dataclass
class Episode:
    left: np.ndarray   # (T, 6) world-frame leader (wok) poses
    right: np.ndarray  # (T, 6) follower (spatula) poses


def fit_normaliser(episodes: list[Episode]) -> PoseNormaliser:
    """The pose normaliser of a split: mean/std of [leader | follower] poses, and their range for nDTW."""
    return PoseNormaliser.fit(np.concatenate([np.concatenate([e.left, e.right], 1) for e in episodes]))


@dataclass
class TrainConfig:
    epochs: int = 30
    context: int = 64
    stride: int = 4
    batch_size: int = 16
    lr: float = 3e-4
    warmup_epochs: int = 5
    gamma: float = 0.1
    mse_weight: float = 0.0
    teacher_noise: float = StructuredTransformerConfig.teacher_noise  # the policy's default (see there)
    seed: int = 0


@dataclass
class History:
    train_loss: list[float] = field(default_factory=list)
    val_ndtw: list[float] = field(default_factory=list)
    best_epoch: int = -1
    seconds: float = 0.0


def windows(episodes: list[Episode], norm: PoseNormaliser, context: int, stride: int) -> torch.Tensor:
    """(N, context + 1, 12) normalised windows [a_{t-1} .. a_{t+context-1}] (a_{-1} := a_0 at a start)."""
    out = []
    for e in episodes:
        a = np.concatenate([norm.normalise(e.left, LEADER), norm.normalise(e.right, FOLLOWER)], 1)
        a = np.concatenate([a[:1], a])
        for s in range(0, len(a) - context - 1 + 1, stride):
            out.append(a[s:s + context + 1])
    return torch.tensor(np.stack(out), dtype=torch.float32)


def generate(model: nn.Module, episode: Episode, norm: PoseNormaliser) -> np.ndarray:
    """Fully auto-regressive right trajectory (world frame) for an episode's left motion."""
    model.eval()
    left = torch.tensor(norm.normalise(episode.left, LEADER), dtype=torch.float32)[None]
    r0 = torch.tensor(norm.normalise(episode.right[0], FOLLOWER), dtype=torch.float32)[None]
    with torch.no_grad():
        out = model.rollout(left, r0)[0].numpy()
    return norm.unnormalise(out, FOLLOWER)


def evaluate(model: nn.Module, episodes: list[Episode], norm: PoseNormaliser) -> float:
    return float(np.mean([ndtw(generate(model, e, norm), e.right, norm.lo[FOLLOWER], norm.hi[FOLLOWER]) for e in episodes]))


def train_follower(model: nn.Module, train: list[Episode], val: list[Episode], norm: PoseNormaliser,
                   cfg: TrainConfig, desc: str = "train",
                   validate: Callable[[nn.Module], float] | None = None) -> History:
    """Train `model` on `train` (in `norm`'s units); `validate(model)` scores each epoch, lower is better
    (default: the auto-regressive nDTW on `val` in `norm`'s range), and its best epoch's weights are kept."""
    if validate is None:
        validate = lambda m: evaluate(m, val, norm)  # noqa: E731
    torch.manual_seed(cfg.seed)
    data = windows(train, norm, cfg.context, cfg.stride)
    steps_per_epoch = math.ceil(len(data) / cfg.batch_size)
    total, warmup = cfg.epochs * steps_per_epoch, cfg.warmup_epochs * steps_per_epoch
    optim = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.LambdaLR(optim, lambda s: (s + 1) / warmup if s < warmup else
                                              0.5 * (1 + math.cos(math.pi * (s - warmup) / max(1, total - warmup))))
    hist, best, start = History(), None, time.time()
    gen = torch.Generator().manual_seed(cfg.seed)
    bar = tqdm(range(cfg.epochs), desc=desc, unit="epoch")
    for epoch in bar:
        model.train()
        losses = []
        for idx in torch.randperm(len(data), generator=gen).split(cfg.batch_size):
            batch = data[idx]
            loss, _ = follower_loss(model, batch[:, 1:, LEADER], batch[:, 1:, FOLLOWER], batch[:, 0, FOLLOWER], cfg.gamma,
                                    cfg.mse_weight, cfg.teacher_noise)
            optim.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            optim.step()
            sched.step()
            losses.append(loss.item())
        hist.train_loss.append(float(np.mean(losses)))
        hist.val_ndtw.append(validate(model))
        if hist.best_epoch < 0 or hist.val_ndtw[-1] < hist.val_ndtw[hist.best_epoch]:
            hist.best_epoch, best = epoch, copy.deepcopy(model.state_dict())
        bar.set_postfix(loss=f"{hist.train_loss[-1]:.4f}", val_ndtw=f"{hist.val_ndtw[-1]:.5f}")
    model.load_state_dict(best)
    hist.seconds = time.time() - start
    return hist
