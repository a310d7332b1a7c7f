"""The tool arms' controllers: ManiSkill's absolute end-effector pose control, with a lean CPU path.

`ToolPoseController` is ManiSkill's `PDEEPoseController` (absolute pose in the robot root frame, xyz +
intrinsic "XYZ" Euler angles, IK then joint PD) with the same IK solver on CPU: SAPIEN's Pinocchio CLIK,
warm-started at the arm's current joint positions, up to 100 iterations. What differs is the pose
arithmetic around it. ManiSkill's CPU path builds the target and two unused current-pose products out of
batched torch `Pose` ops, about 2.8 ms per arm per control step at batch size 1 while the solver itself
takes 0.05 ms; here the target is a few SAPIEN pose ops. The GPU path is ManiSkill's, unchanged.

On failure the arm holds its posture, as in ManiSkill (`_target_qpos is _start_qpos`, which the task reads
to flag `info["ik_failed"]`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from mani_skill.agents.controllers import PDEEPoseController, PDEEPoseControllerConfig

from .poses import intrinsic_xyz_to_pose

IK_MAX_ITERATIONS = 100  # ManiSkill's CPU default


class ToolPoseController(PDEEPoseController):
    config: "ToolPoseControllerConfig"

    def set_action(self, action):
        if self.scene.gpu_sim_enabled or self.config.use_delta or self.config.use_target:
            return super().set_action(action)
        action = self._preprocess_action(action)
        self._step = 0
        kin = self.kinematics
        qpos = self.articulation.get_qpos()
        self._start_qpos = qpos[..., self.active_joint_indices]
        target = intrinsic_xyz_to_pose(action[0].cpu().numpy())
        q0 = qpos[0, kin.pmodel_active_joint_indices].cpu().numpy()
        result, success, _ = kin.pmodel.compute_inverse_kinematics(
            kin.end_link_idx, target, initial_qpos=q0, active_qmask=kin.qmask, max_iterations=IK_MAX_ITERATIONS)
        if success:
            self._target_qpos = torch.as_tensor(result[kin.pmodel_controlled_joint_indices][None],
                                                dtype=torch.float32, device=self.device)
        else:
            self._target_qpos = self._start_qpos
        if self.config.interpolate:
            self._step_size = (self._target_qpos - self._start_qpos) / self._sim_steps
        else:
            self.set_drive_targets(self._target_qpos)


@dataclass
class ToolPoseControllerConfig(PDEEPoseControllerConfig):
    controller_cls = ToolPoseController

