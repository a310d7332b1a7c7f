"""Soft-DTW (Cuturi & Blondel, 2017) as a differentiable training loss, in plain torch.

Written here (vectorised anti-diagonal recursion, autograd for the gradient) because the libraries surveyed
either cast to float32 silently (pysdtw), copy CUDA tensors to the CPU (tslearn) or compile CUDA at run time
(ddtw); this one runs in the input's dtype and device, and at our window lengths (<= 128) costs milliseconds.
"""

from __future__ import annotations

import torch


def soft_dtw(x: torch.Tensor, y: torch.Tensor, gamma: float = 0.1) -> torch.Tensor:
    """(B,) soft-DTW between x (B, N, D) and y (B, M, D) with squared Euclidean local cost.

    The recursion runs over the anti-diagonals k = i + j of R. Everything that does not depend on R (each
    diagonal's indices, its mask and its local costs, gathered in one indexing op) is made before the loop, so
    the loop holds only the soft minimum: the same arithmetic, in the same order, as gathering each diagonal in
    turn, and the same value and gradient bit for bit (tests/test_coordination.py), at about 0.75x the time."""
    cost = torch.cdist(x, y).pow(2)  # (B, N, M)
    b, n, m = cost.shape
    big = torch.finfo(cost.dtype).max / 4
    i = torch.arange(0, n + 1, device=cost.device)  # row index of each entry of an anti-diagonal
    j = torch.arange(2, n + m + 1, device=cost.device)[:, None] - i  # (K, n + 1): column of entry i on diagonal k
    valid = (i >= 1) & (j >= 1) & (j <= m)
    diagonals = cost[:, (i - 1).clamp(0, n - 1).expand_as(j), (j - 1).clamp(0, m - 1)]  # (B, K, n + 1)
    # r_k[:, i] = R[i, k - i]; R[0, 0] = 0, R[i, 0] = R[0, j] = +inf
    r_prev2 = torch.full((b, n + 1), big, dtype=cost.dtype, device=cost.device)
    r_prev2[:, 0] = 0.0                                                  # k = 0
    r_prev1 = torch.full((b, n + 1), big, dtype=cost.dtype, device=cost.device)  # k = 1
    pad = torch.full((b, 1), big, dtype=cost.dtype, device=cost.device)
    outside = torch.full((b, n + 1), big, dtype=cost.dtype, device=cost.device)
    for c, inside in zip(diagonals.unbind(1), valid.unbind(0)):  # k = 2 .. n + m
        diag = torch.cat([pad, r_prev2[:, :-1]], 1)   # R[i-1, j-1]
        up = torch.cat([pad, r_prev1[:, :-1]], 1)     # R[i-1, j]
        left = r_prev1                                # R[i, j-1]
        soft_min = -gamma * torch.logsumexp(torch.stack([diag, up, left]) / -gamma, dim=0)
        r = torch.where(inside, c + soft_min, outside)
        r_prev2, r_prev1 = r_prev1, r
    return r_prev1[:, n]
