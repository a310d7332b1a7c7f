"""Baseline followers with the Structured-Transformer's interface (teacher-forced forward, auto-regressive
rollout), trained by the same `training.train_follower` on the same splits; and `RelativeFrameRidge`, the
simplest model that could explain the demonstrator, fitted in closed form."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch import Tensor, nn


class LSTMSeq2Seq(nn.Module):
    """Causal LSTM seq2seq: an encoder LSTM over the left history, a decoder LSTM over the shifted right
    history concatenated with the encoder state of the same step, and a linear head."""

    def __init__(self, hidden: int = 210, layers: int = 2):
        super().__init__()
        self.encoder = nn.LSTM(6, hidden, layers, batch_first=True)
        self.decoder = nn.LSTM(6 + hidden, hidden, layers, batch_first=True)
        self.head = nn.Linear(hidden, 6)

    def forward(self, left: Tensor, right_in: Tensor) -> Tensor:
        memory, _ = self.encoder(left)
        out, _ = self.decoder(torch.cat([right_in, memory], -1))
        return self.head(out)

    @torch.no_grad()
    def rollout(self, left: Tensor, right_init: Tensor) -> Tensor:
        memory, _ = self.encoder(left)
        state, prev, outs = None, right_init[:, None], []
        for t in range(left.shape[1]):
            out, state = self.decoder(torch.cat([prev, memory[:, t:t + 1]], -1), state)
            prev = self.head(out)
            outs.append(prev[:, 0])
        return torch.stack(outs, 1)


class RelativeFrameRidge:
    """The spatula in the wok's frame as a linear function of the wok's recent motion (a BiRP-style relative
    parameterisation, Liu et al. 2023), by ridge regression. Closed form: three lines of linear algebra.

    Features at step t: for each of `window` past steps k (every `stride`-th), the wok's position then,
    relative to now and in the wok's frame now, and its roll/pitch/yaw then minus now; the wok's roll, pitch
    and yaw now; a bias. Target: the spatula's position relative to the wok in the wok's frame, and its
    roll/pitch/yaw minus the wok's. Nothing is fed back: the spatula follows the wok, open loop.
    """

    def __init__(self, window: int = 25, stride: int = 1, ridge: float = 1e-3):
        self.window, self.stride, self.ridge = window, stride, ridge
        self.weights = self.mean = self.scale = None

    def features(self, left: np.ndarray) -> np.ndarray:
        left = np.asarray(left, dtype=np.float64)
        rot_t = Rotation.from_euler("xyz", left[:, 3:6]).inv()
        columns = []
        for k in range(0, self.window * self.stride, self.stride):
            past = left[np.maximum(np.arange(len(left)) - k, 0)]
            columns += [rot_t.apply(past[:, :3] - left[:, :3]), past[:, 3:6] - left[:, 3:6]]
        return np.concatenate(columns + [left[:, 3:6]], 1)

    @staticmethod
    def relative(left: np.ndarray, right: np.ndarray) -> np.ndarray:
        rot_t = Rotation.from_euler("xyz", np.asarray(left)[:, 3:6]).inv()
        return np.concatenate([rot_t.apply(right[:, :3] - left[:, :3]), right[:, 3:6] - left[:, 3:6]], 1)

    def fit(self, lefts: list[np.ndarray], rights: list[np.ndarray]) -> "RelativeFrameRidge":
        x = np.concatenate([self.features(left) for left in lefts])
        y = np.concatenate([self.relative(left, right) for left, right in zip(lefts, rights)])
        self.mean, self.scale = x.mean(0), x.std(0) + 1e-9
        z = np.concatenate([(x - self.mean) / self.scale, np.ones((len(x), 1))], 1)
        self.weights = np.linalg.solve(z.T @ z + self.ridge * len(z) * np.eye(z.shape[1]), z.T @ y)
        return self

    def rollout_follower(self, left: np.ndarray) -> np.ndarray:
        """(T, 6) world spatula poses for a (T, 6) world wok motion."""
        if self.weights is None:
            raise RuntimeError("RelativeFrameRidge: call fit() before rollout_follower()")
        left = np.asarray(left, dtype=np.float64)
        z = np.concatenate([(self.features(left) - self.mean) / self.scale, np.ones((len(left), 1))], 1)
        rel = z @ self.weights
        rot = Rotation.from_euler("xyz", left[:, 3:6])
        return np.concatenate([left[:, :3] + rot.apply(rel[:, :3]), left[:, 3:6] + rel[:, 3:6]], 1)
