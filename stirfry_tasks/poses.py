"""World-frame 6-D tool poses (x, y, z, roll, pitch, yaw) <-> ManiSkill poses.

roll, pitch, yaw are the usual fixed-axis angles: R = Rz(yaw) Ry(pitch) Rx(roll) (scipy "xyz"). ManiSkill's
absolute EE controller wants intrinsic "XYZ" Euler angles in the robot root frame, a different convention,
so actions are converted through rotation matrices, never by copying angles. The closed forms below run
every control step; they replace chains of small Pose ops whose per-op overhead dominated on CPU.
"""

from __future__ import annotations

import torch

from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix
from mani_skill.utils.structs.pose import Pose


def rpy_to_matrix(rpy: torch.Tensor) -> torch.Tensor:
    """(..., 3) roll, pitch, yaw -> (..., 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = torch.cos(rpy[..., 0]), torch.sin(rpy[..., 0])
    cp, sp = torch.cos(rpy[..., 1]), torch.sin(rpy[..., 1])
    cy, sy = torch.cos(rpy[..., 2]), torch.sin(rpy[..., 2])
    return torch.stack([
        torch.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
        torch.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
        torch.stack([-sp, cp * sr, cp * cr], -1),
    ], -2)


def matrix_to_rpy(m: torch.Tensor) -> torch.Tensor:
    roll = torch.atan2(m[..., 2, 1], m[..., 2, 2])
    pitch = torch.asin((-m[..., 2, 0]).clamp(-1.0, 1.0))
    yaw = torch.atan2(m[..., 1, 0], m[..., 0, 0])
    return torch.stack([roll, pitch, yaw], -1)


def matrix_to_intrinsic_xyz(m: torch.Tensor) -> torch.Tensor:
    """R = Rx(a) Ry(b) Rz(c) -> (a, b, c), ManiSkill's "XYZ" convention."""
    a = torch.atan2(-m[..., 1, 2], m[..., 2, 2])
    b = torch.asin(m[..., 0, 2].clamp(-1.0, 1.0))
    c = torch.atan2(-m[..., 0, 1], m[..., 0, 0])
    return torch.stack([a, b, c], -1)


def pose_to_xyzrpy(pose: Pose) -> torch.Tensor:
    """(B, 6) world x, y, z, roll, pitch, yaw of a batched pose."""
    return torch.cat([pose.p, matrix_to_rpy(quaternion_to_matrix(pose.q))], dim=-1)


def world_to_root_action(x: torch.Tensor, root: Pose) -> torch.Tensor:
    """World-frame 6-D tool pose -> the (xyz, intrinsic XYZ Euler) root-frame action of pd_ee_pose."""
    root_rot_t = quaternion_to_matrix(root.q).transpose(-1, -2)
    p = (root_rot_t @ (x[..., :3] - root.p)[..., None])[..., 0]
    rot = root_rot_t @ rpy_to_matrix(x[..., 3:6])
    return torch.cat([p, matrix_to_intrinsic_xyz(rot)], dim=-1)
