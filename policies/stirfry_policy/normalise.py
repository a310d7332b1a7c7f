"""World poses <-> the follower network's units: the one pose normaliser of the policy and the trainer.

Mean/std per dimension of the 12-D [leader | follower] pose vector, from the dataset statistics (the same
statistics LeRobot's processor normalises the batch's `observation.state` and `action` with, at the policy's
boundary). The policy needs its own because the DMP leader plans in world poses, which the follower reads
normalised. Works on numpy arrays and torch tensors alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

STD_FLOOR = 1e-8  # a dimension that never moves keeps a unit-free, finite scale


@dataclass
class PoseNormaliser:
    mean: Any   # (12,) numpy array or torch tensor
    std: Any    # (12,), every entry > 0
    lo: Any = None  # (12,) min / max of the poses it was fitted to: nDTW's range
    hi: Any = None

    @classmethod
    def fit(cls, poses: np.ndarray) -> "PoseNormaliser":
        """From (N, 12) poses."""
        return cls(poses.mean(0), poses.std(0) + STD_FLOOR, poses.min(0), poses.max(0))

    @classmethod
    def from_stats(cls, mean, std) -> "PoseNormaliser":
        """From dataset statistics whose std may be 0 in a dimension (torch tensors)."""
        return cls(mean, std.clamp_min(STD_FLOOR))

    def normalise(self, poses, arm: slice):
        return (poses - self.mean[arm]) / self.std[arm]

    def unnormalise(self, poses, arm: slice):
        return poses * self.std[arm] + self.mean[arm]
