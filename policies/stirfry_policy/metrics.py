"""Coordination metrics, defined once and used everywhere.

nDTW(a, b; lo, hi): both (T, 6) trajectories are min-max normalised per dimension with the *training split's*
range [lo, hi], DTW with squared Euclidean local cost is computed exactly (dtaidistance's C implementation),
and the accumulated cost is divided by the length of the optimal warping path.

Aligned RMSE: along that same optimal path, the RMS position error in mm and rotation error in degrees, in
world units.

DTW forgives timing, and timing is what coordination is about, so two measures do not warp:
unwarped RMSE compares the poses at the same instants, and the lag is the delay that best lines one
trajectory up with the other (cross-correlation).
"""

from __future__ import annotations

import numpy as np
from dtaidistance import dtw, dtw_ndim
from scipy.spatial.transform import Rotation


def _path(a: np.ndarray, b: np.ndarray) -> tuple[float, list[tuple[int, int]]]:
    distance, paths = dtw_ndim.warping_paths(a, b, use_c=True)
    return float(distance) ** 2, dtw.best_path(paths)  # dtaidistance returns sqrt of the summed squared cost


def ndtw(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    span = np.where(np.asarray(hi) - np.asarray(lo) > 1e-12, np.asarray(hi) - np.asarray(lo), 1.0)
    na, nb = ((np.asarray(x, dtype=np.float64) - lo) / span for x in (a, b))
    cost, path = _path(na, nb)
    return cost / len(path)


def aligned_rmse(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[float, float]:
    """(position RMSE [mm], rotation RMSE [deg]) along the nDTW-optimal alignment of a and b."""
    span = np.where(np.asarray(hi) - np.asarray(lo) > 1e-12, np.asarray(hi) - np.asarray(lo), 1.0)
    _, path = _path((a - lo) / span, (b - lo) / span)
    i, j = np.array(path).T
    diff = np.asarray(a)[i] - np.asarray(b)[j]
    return (float(np.sqrt((diff[:, :3] ** 2).sum(1).mean()) * 1000),
            float(np.degrees(np.sqrt((diff[:, 3:] ** 2).sum(1).mean()))))


def unwarped_rmse(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(position RMSE [mm], rotation RMSE [deg]) of two (T, 6) world poses at the same instants, rotation as the
    angle of R_a^T R_b. For two spatula trajectories against the same wok motion these are the errors in the
    wok's frame too (a rotation of both changes neither)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    position = np.sqrt(((a[:, :3] - b[:, :3]) ** 2).sum(1).mean()) * 1000
    relative = Rotation.from_euler("xyz", a[:, 3:6]).inv() * Rotation.from_euler("xyz", b[:, 3:6])
    return float(position), float(np.degrees(np.sqrt((relative.magnitude() ** 2).mean())))


def _standardised(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """a and b over the dimensions in which b moves, each mean-removed and divided by b's per-dimension std."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    scale = b.std(0)
    keep = scale > 1e-9
    return (a[:, keep] - a[:, keep].mean(0)) / scale[keep], (b[:, keep] - b[:, keep].mean(0)) / scale[keep]


def phase_correlation(a: np.ndarray, b: np.ndarray) -> float:
    """The correlation of a with b at the same instants, over the dimensions in which b moves: each (T, D)
    trajectory mean-removed and scaled by b's per-dimension spread, then sum(a b) / sqrt(sum(a^2) sum(b^2)).
    +1 in phase, -1 in anti-phase, 0 unrelated."""
    za, zb = _standardised(a, b)
    return float((za * zb).sum() / np.sqrt((za**2).sum() * (zb**2).sum() + 1e-300))


def lag_s(a: np.ndarray, b: np.ndarray, dt: float, max_lag_s: float = 0.5) -> float:
    """How far a runs behind b [s] (negative: ahead): the shift within +-max_lag_s that maximises the
    cross-correlation of their mean-removed, per-dimension standardised (T, D) trajectories, summed over D."""
    za, zb = _standardised(a, b)
    best, best_shift = -np.inf, 0
    for shift in range(-int(round(max_lag_s / dt)), int(round(max_lag_s / dt)) + 1):
        x, y = (za[shift:], zb[:len(zb) - shift]) if shift >= 0 else (za[:shift], zb[-shift:])
        score = (x * y).sum() / len(x)
        if score > best:
            best, best_shift = score, shift
    return best_shift * dt
