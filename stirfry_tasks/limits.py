"""The Franka Emika Panda's published limits, and what an executed motion asks of them.

The numbers are Franka's "Robot and interface specifications" (FCI documentation): per joint the velocity
limit q_dot_max and the torque limit tau_max, and at the end effector the Cartesian translational velocity and
acceleration limits p_dot_max / p_ddot_max and their rotational counterparts. A motion a real Panda could run
stays within all of them.

`motion_load(...)` reads an executed motion of the wok arm (joint positions and the wok's world poses, at the
control rate) and reports each limit's peak use as a ratio, 1 = at the limit. Velocities and accelerations
are central differences of the positions at the control rate: the path the arm follows. (The simulated joint
velocity at the end of a control step is not: the PD drive jumps to each new target in the first physics
substep and rests in the next, so its end-of-step velocity is about half the path's.) Joint torques are
the arm's inverse dynamics (Pinocchio, the wok included as the tool link) plus the content's weight and
inertia carried at the wok's rim centre, as if it moved with the wok: an upper bound while the content is in
the air.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial.transform import Rotation

JOINT_VELOCITY = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])  # [rad/s] q_dot_max, joints 1-7
JOINT_TORQUE = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])        # [N m] tau_max
TOOL_SPEED = 1.7                 # [m/s]    p_dot_max, translational
TOOL_ACCELERATION = 13.0         # [m/s^2]  p_ddot_max
TOOL_ANGULAR_SPEED = 2.5         # [rad/s]  rotational velocity limit
TOOL_ANGULAR_ACCELERATION = 25.0  # [rad/s^2]
GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class MotionLoad:
    """Each limit's peak use over a motion, as a ratio to the limit (1 = at it), with the peaks themselves."""

    joint_velocity: float        # max over joints and steps of |q_dot| / q_dot_max
    joint_torque: float          # max over joints and steps of |tau| / tau_max
    tool_speed: float
    tool_acceleration: float
    tool_angular_speed: float
    tool_angular_acceleration: float
    peak_tool_speed_m_s: float
    peak_tool_acceleration_m_s2: float
    peak_joint_torque_N_m: tuple[float, ...]

    @property
    def worst(self) -> float:
        """The largest ratio: the motion is within the limits when it is at most 1."""
        return max(self.joint_velocity, self.joint_torque, self.tool_speed, self.tool_acceleration,
                   self.tool_angular_speed, self.tool_angular_acceleration)

    @property
    def within(self) -> bool:
        return self.worst <= 1.0

    def to_dict(self) -> dict:
        return {**{k: round(v, 4) if isinstance(v, float) else v for k, v in asdict(self).items()},
                "worst": round(self.worst, 4), "within": self.within}


def tool_rates(poses: np.ndarray, dt: float) -> tuple[np.ndarray, ...]:
    """(T,) speed, acceleration, angular speed and angular acceleration magnitudes of (T, 6) world poses
    (x, y, z, roll, pitch, yaw) sampled every `dt` (central differences)."""
    velocity = np.gradient(poses[:, :3], dt, axis=0)
    acceleration = np.gradient(velocity, dt, axis=0)
    rot = Rotation.from_euler("xyz", poses[:, 3:6])
    # the rotation between neighbouring samples, as a world-frame rotation vector per dt
    step = (rot[1:] * rot[:-1].inv()).as_rotvec() / dt
    omega = np.concatenate([step[:1], (step[1:] + step[:-1]) / 2, step[-1:]])
    alpha = np.gradient(omega, dt, axis=0)
    return (np.linalg.norm(velocity, axis=1), np.linalg.norm(acceleration, axis=1), np.linalg.norm(omega, axis=1),
            np.linalg.norm(alpha, axis=1))


def joint_speed_ratios(qpos: np.ndarray, dt: float) -> np.ndarray:
    """(T, 7) |q_dot| / q_dot_max of one arm's joint path (T, 7) sampled every `dt` (central differences):
    above 1, a joint turns faster than a Panda's."""
    return np.abs(np.gradient(np.asarray(qpos, dtype=np.float64), dt, axis=0)) / JOINT_VELOCITY


def joint_torques(model, tool_link: int, qpos: np.ndarray, dt: float, payload_kg: float = 0.0,
                  tool_acceleration: np.ndarray | None = None) -> np.ndarray:
    """(T, 7) joint torques that the executed joint path (T, 7) needs: Pinocchio's inverse dynamics of the arm
    and its tool (`model`, the arm's PinocchioModel; velocities and accelerations by central differences), plus
    a payload of `payload_kg` at the tool link's origin with the world acceleration (T, 3) `tool_acceleration`."""
    qpos = np.asarray(qpos, dtype=np.float64)
    qvel = np.gradient(qpos, dt, axis=0)
    qacc = np.gradient(qvel, dt, axis=0)
    tau = np.array([model.compute_inverse_dynamics(q, v, a) for q, v, a in zip(qpos, qvel, qacc)])
    if payload_kg and tool_acceleration is not None:
        for t, q in enumerate(qpos):
            model.compute_full_jacobian(q)
            linear = model.get_link_jacobian(tool_link, local=True)[:3]  # the link origin's, root frame
            tau[t] += linear.T @ (payload_kg * (tool_acceleration[t] - GRAVITY))
    return tau


def motion_load(qpos: np.ndarray, tool_poses: np.ndarray, dt: float, model, tool_link: int,
                payload_kg: float = 0.0) -> MotionLoad:
    """What the executed wok-arm motion, (T, 7) joint positions and (T, 6) wok poses every `dt`, asks of the
    Panda's limits."""
    speed, acc, omega, alpha = tool_rates(tool_poses, dt)
    acceleration = np.gradient(np.gradient(tool_poses[:, :3], dt, axis=0), dt, axis=0)
    tau = joint_torques(model, tool_link, qpos, dt, payload_kg, acceleration)
    return MotionLoad(
        joint_velocity=float(joint_speed_ratios(qpos, dt).max()),
        joint_torque=float((np.abs(tau) / JOINT_TORQUE).max()),
        tool_speed=float(speed.max() / TOOL_SPEED), tool_acceleration=float(acc.max() / TOOL_ACCELERATION),
        tool_angular_speed=float(omega.max() / TOOL_ANGULAR_SPEED),
        tool_angular_acceleration=float(alpha.max() / TOOL_ANGULAR_ACCELERATION),
        peak_tool_speed_m_s=float(speed.max()), peak_tool_acceleration_m_s2=float(acc.max()),
        peak_joint_torque_N_m=tuple(round(float(x), 2) for x in np.abs(tau).max(0)))
