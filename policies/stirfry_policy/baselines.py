"""Baseline followers with the Structured-Transformer's interface (teacher-forced forward, auto-regressive
rollout), trained by the same `training.train_follower` on the same splits."""

from __future__ import annotations

import torch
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
