"""World-frame 6-D tool poses (x, y, z, roll, pitch, yaw) <-> ManiSkill poses.

roll, pitch, yaw are the usual fixed-axis angles: R = Rz(yaw) Ry(pitch) Rx(roll) (scipy "xyz"). ManiSkill's
absolute EE controller wants intrinsic "XYZ" Euler angles in the robot root frame, a different convention,
so actions are converted through rotation matrices, never by copying angles. The closed forms below run
every control step; they replace chains of small Pose ops whose per-op overhead dominated on CPU.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.utils.geometry.rotation_conversions import quaternion_to_matrix
from mani_skill.utils.structs.pose import Pose


def _library(m):
    """numpy or torch, whichever `m` comes from: the conversions below are written once for both."""
    return torch if torch.is_tensor(m) else np


def rpy_to_matrix(rpy):
    """(..., 3) roll, pitch, yaw (torch or numpy) -> (..., 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll)."""
    xp = _library(rpy)
    cr, sr = xp.cos(rpy[..., 0]), xp.sin(rpy[..., 0])
    cp, sp = xp.cos(rpy[..., 1]), xp.sin(rpy[..., 1])
    cy, sy = xp.cos(rpy[..., 2]), xp.sin(rpy[..., 2])
    return xp.stack([
        xp.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
        xp.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
        xp.stack([-sp, cp * sr, cp * cr], -1),
    ], -2)


def matrix_to_rpy(m):
    """(..., 3, 3) rotation (torch or numpy) -> (..., 3) roll, pitch, yaw of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    xp = _library(m)
    roll = xp.arctan2(m[..., 2, 1], m[..., 2, 2])
    pitch = xp.arcsin(xp.clip(-m[..., 2, 0], -1.0, 1.0))
    yaw = xp.arctan2(m[..., 1, 0], m[..., 0, 0])
    return xp.stack([roll, pitch, yaw], -1)


def matrix_to_intrinsic_xyz(m):
    """R = Rx(a) Ry(b) Rz(c) -> (a, b, c), ManiSkill's "XYZ" convention (torch or numpy)."""
    xp = _library(m)
    a = xp.arctan2(-m[..., 1, 2], m[..., 2, 2])
    b = xp.arcsin(xp.clip(m[..., 0, 2], -1.0, 1.0))
    c = xp.arctan2(-m[..., 0, 1], m[..., 0, 0])
    return xp.stack([a, b, c], -1)


def pose_in_frame(frame, pose):
    """(..., 6) world poses -> the same poses in the frame of the (..., 6) world pose `frame` (torch or numpy):
    position relative to the frame's origin in its axes, and the roll, pitch, yaw of R_frame^T R_pose."""
    rot_t = rpy_to_matrix(frame[..., 3:6]).swapaxes(-1, -2)
    position = (rot_t @ (pose[..., :3] - frame[..., :3])[..., None])[..., 0]
    return _library(pose).concatenate([position, matrix_to_rpy(rot_t @ rpy_to_matrix(pose[..., 3:6]))], -1)


def pose_from_frame(frame, local):
    """The inverse of pose_in_frame: (..., 6) poses in the frame of the (..., 6) world pose `frame` -> world."""
    rot = rpy_to_matrix(frame[..., 3:6])
    position = frame[..., :3] + (rot @ local[..., :3, None])[..., 0]
    return _library(local).concatenate([position, matrix_to_rpy(rot @ rpy_to_matrix(local[..., 3:6]))], -1)


def pose_to_xyzrpy(pose: Pose) -> torch.Tensor:
    """(B, 6) world x, y, z, roll, pitch, yaw of a batched pose."""
    return torch.cat([pose.p, matrix_to_rpy(quaternion_to_matrix(pose.q))], dim=-1)


def world_to_root_action(x: torch.Tensor, root: Pose) -> torch.Tensor:
    """World-frame 6-D tool pose -> the (xyz, intrinsic XYZ Euler) root-frame action of pd_ee_pose."""
    root_rot_t = quaternion_to_matrix(root.q).transpose(-1, -2)
    p = (root_rot_t @ (x[..., :3] - root.p)[..., None])[..., 0]
    rot = root_rot_t @ rpy_to_matrix(x[..., 3:6])
    return torch.cat([p, matrix_to_intrinsic_xyz(rot)], dim=-1)


# One pose at a time for the CPU simulation (one env), where a SAPIEN pose op (C++) costs a fraction of a
# batched torch op. sapien.Pose.set_rpy takes the same R = Rz(yaw) Ry(pitch) Rx(roll).

def world_to_root_action_np(x: np.ndarray, root: sapien.Pose) -> np.ndarray:
    """world_to_root_action for one (6,) pose, in numpy."""
    world = sapien.Pose(np.asarray(x[:3], dtype=np.float32))
    world.set_rpy(np.asarray(x[3:6], dtype=np.float32))
    local = root.inv() * world
    m = local.to_transformation_matrix().astype(np.float64)
    return np.concatenate([local.p, matrix_to_intrinsic_xyz(m[:3, :3])])


def intrinsic_xyz_to_pose(action: np.ndarray) -> sapien.Pose:
    """(6,) xyz + intrinsic XYZ Euler angles (pd_ee_pose's action) -> the pose, R = Rx(a) Ry(b) Rz(c)."""
    half = np.asarray(action[3:6], dtype=np.float64) / 2
    c, s = np.cos(half), np.sin(half)
    pose = sapien.Pose(q=[c[0], s[0], 0, 0]) * sapien.Pose(q=[c[1], 0, s[1], 0]) * sapien.Pose(q=[c[2], 0, 0, s[2]])
    pose.set_p(np.asarray(action[:3], dtype=np.float32))
    return pose


def pose_to_xyzrpy_np(pose: sapien.Pose) -> np.ndarray:
    """(6,) world x, y, z, roll, pitch, yaw of one SAPIEN pose (the angles as matrix_to_rpy takes them)."""
    m = pose.to_transformation_matrix().astype(np.float64)
    return np.concatenate([pose.p, matrix_to_rpy(m[:3, :3])])
