"""The tool arms' controllers: ManiSkill's absolute end-effector pose control, with a lean CPU path.

`ToolPoseController` is ManiSkill's `PDEEPoseController` (absolute pose in the robot root frame, xyz +
intrinsic "XYZ" Euler angles, IK then joint PD) with the same IK solver on CPU: SAPIEN's Pinocchio CLIK,
warm-started at the arm's current joint positions, up to 100 iterations. What differs is the pose
arithmetic around it. ManiSkill's CPU path builds the target and two unused current-pose products out of
batched torch `Pose` ops, which at batch size 1 cost far more than the solver itself (docs/design.md); here
the target is a few SAPIEN pose ops. The GPU path is ManiSkill's, unchanged.

On failure the arm holds its posture, as in ManiSkill (`_target_qpos is _start_qpos`, which the task reads
to flag `info["ik_failed"]`).

`feedforward=True` (CPU) adds what a soft joint PD needs to track a moving target: velocity targets at the
targets' rate of change (so the damping does not pull against the motion) and the inertial joint torques
M(q) qdd* of the targets' acceleration (finite differences over control steps; M from Pinocchio; the
arm's links carry no gravity in ManiSkill, so nothing else is owed). The PD then only corrects errors and
contact: the compliant spatula (`pd_ee_pose_compliant`) tracks in free space and yields, with a force set
by its stiffness and bounded by its force limit, where the wok or the food is in its way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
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
        if self.config.feedforward:
            self._feed_forward(qpos[0].cpu().numpy())

    def _feed_forward(self, qpos: np.ndarray) -> None:
        """Velocity targets and inertial joint torques M(q) qdd* from the targets' finite differences."""
        previous = self._previous_target if self._previous_target is not None else self._target_qpos
        velocity = (self._target_qpos - previous) * self._control_freq
        previous_velocity = self._previous_velocity if self._previous_velocity is not None else velocity
        acceleration = ((velocity - previous_velocity) * self._control_freq)[0].cpu().numpy().astype(np.float64)
        self.set_drive_velocity_targets(velocity)
        self._previous_target, self._previous_velocity = self._target_qpos, velocity
        kin = self.kinematics
        mass = kin.pmodel.compute_generalized_mass_matrix(qpos[kin.pmodel_active_joint_indices].astype(np.float64))
        torque = np.zeros(self.articulation.max_dof, dtype=np.float32)
        controlled = np.asarray(kin.pmodel_controlled_joint_indices)
        torque[np.asarray(self.active_joint_indices.cpu())] = (mass[np.ix_(controlled, controlled)] @ acceleration)
        self._torque = torch.from_numpy(torque)[None]

    _previous_target = _previous_velocity = _torque = None

    def before_simulation_step(self):
        super().before_simulation_step()
        if self._torque is not None:
            self.articulation.set_qf(self._torque)

    def reset(self):
        super().reset()
        self._previous_target = self._previous_velocity = self._torque = None
        if self.config.feedforward:
            self.set_drive_velocity_targets(torch.zeros_like(self.qpos))
            self.articulation.set_qf(torch.zeros(1, self.articulation.max_dof))

    def set_drive_velocity_targets(self, targets):
        self.articulation.set_joint_drive_velocity_targets(targets, self.joints, self.active_joint_indices)


@dataclass
class ToolPoseControllerConfig(PDEEPoseControllerConfig):
    feedforward: bool = False  # velocity targets and inertial torques from the targets' motion (CPU)
    controller_cls = ToolPoseController

