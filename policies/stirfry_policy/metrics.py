"""Coordination metrics, defined once and used everywhere.

nDTW(a, b; lo, hi): both (T, 6) trajectories are min-max normalised per dimension with the *training split's*
range [lo, hi], DTW with squared Euclidean local cost is computed exactly (dtaidistance's C implementation),
and the accumulated cost is divided by the length of the optimal warping path.

Aligned RMSE: along that same optimal path, the RMS position error in mm and rotation error in degrees, in
world units.
"""

from __future__ import annotations

import numpy as np
from dtaidistance import dtw, dtw_ndim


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
