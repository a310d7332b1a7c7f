"""World-frame 6-D tool poses (x, y, z, roll, pitch, yaw) <-> ManiSkill poses.

roll, pitch, yaw are the usual fixed-axis angles: R = Rz(yaw) Ry(pitch) Rx(roll) (scipy "xyz"). ManiSkill's
absolute EE controller wants intrinsic "XYZ" Euler angles in the robot root frame, a different convention,
so actions are converted through rotation matrices, never by copying angles.
"""

from __future__ import annotations

import torch

from mani_skill.utils.geometry.rotation_conversions import (
    euler_angles_to_matrix,
    matrix_to_euler_angles,
    matrix_to_quaternion,
    quaternion_to_matrix,
)
from mani_skill.utils.structs.pose import Pose


def pose_to_xyzrpy(pose: Pose) -> torch.Tensor:
    """(B, 6) world x, y, z, roll, pitch, yaw of a batched pose."""
    zyx = matrix_to_euler_angles(quaternion_to_matrix(pose.q), "ZYX")  # (yaw, pitch, roll)
    return torch.cat([pose.p, zyx.flip(-1)], dim=-1)


def xyzrpy_to_pose(x: torch.Tensor) -> Pose:
    rot = euler_angles_to_matrix(x[..., 3:6].flip(-1), "ZYX")
    return Pose.create_from_pq(x[..., :3], matrix_to_quaternion(rot))


def world_to_root_action(x: torch.Tensor, root: Pose) -> torch.Tensor:
    """World-frame 6-D tool pose -> the (xyz, intrinsic XYZ Euler) root-frame action of pd_ee_pose."""
    local = root.inv() * xyzrpy_to_pose(x)
    return torch.cat([local.p, matrix_to_euler_angles(quaternion_to_matrix(local.q), "XYZ")], dim=-1)
