"""The two tool-arms: a Franka Panda holding the wok (left, leader) and one holding the spatula (right).

Each tool replaces the gripper as a fixed URDF link after `panda_link8`, so it is part of the arm for
dynamics and for IK (ManiSkill's IK needs the end-effector link in the URDF chain). The tool frame
(`wok_frame` / `spatula_frame`) is chosen so that at the rest posture it is aligned with the world axes:
the 12-D pose actions then sit near roll = pitch = yaw = 0, far from Euler-angle wrap-around.

URDFs are generated from `geometry.py` (one source of truth for sizes used by the task logic as well) into
a cache folder, written atomically so that parallel workers never read half a file.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import re
from pathlib import Path

import numpy as np
import sapien
import torch
from scipy.spatial.transform import Rotation

from mani_skill import PACKAGE_ASSET_DIR
from mani_skill.agents.base_agent import BaseAgent, Keyframe
from mani_skill.agents.controllers import PDJointPosControllerConfig, deepcopy_dict
from mani_skill.agents.registration import register_agent
from mani_skill.utils import sapien_utils

from .controllers import ToolPoseControllerConfig
from .files import CACHE, atomic_write
from .geometry import WOOD, Box, SpatulaGeometry, WokGeometry, box_urdf
from .render_meshes import decimated_visual, drawn_full_arms

WOK = WokGeometry()
SPATULA = SpatulaGeometry()

ARM_Y = 0.29  # the paper: two Pandas along world Y, 58 cm apart, both facing +X
LEFT_BASE = sapien.Pose([0.0, ARM_Y, 0.0])
RIGHT_BASE = sapien.Pose([0.0, -ARM_Y, 0.0])
# Rest postures (hand pointing down). Left: flange at (0.556, 0, 0.245) in its base frame; right: flange
# higher, at (0.45, 0, 0.40), so the spatula handle clears the wok rim. Solved once with Pinocchio IK.
LEFT_REST_QPOS = np.array([0.0, 0.3002, 0.0, -2.2003, 0.0, 2.5004, np.pi / 4])
RIGHT_REST_QPOS = np.array([0.0, -0.2548, 0.0, -2.4365, 0.0, 2.1817, np.pi / 4])
# Tool frames at rest, world frame (identity orientation): wok rim centre under the top camera, and the
# spatula blade centre 5 cm above the wok bottom, on the right arm's side of the bowl.
WOK_REST_POSITION = np.array([0.50, 0.0, 0.19])
SPATULA_REST_POSITION = np.array([0.50, -0.06, 0.16])

ARM_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]


def _panda_arm_urdf_body() -> str:
    """panda_stick.urdf up to panda_link8 (hand and stick removed), mesh paths made absolute, the visual meshes
    decimated for the cameras (`render_meshes.decimated_visual`)."""
    src = Path(PACKAGE_ASSET_DIR) / "robots" / "panda" / "panda_stick.urdf"
    text = src.read_text()
    body = text[text.index("<robot"):text.index('<joint name="panda_hand_joint"')]
    body = body[body.index(">") + 1:]
    body = re.sub(r'filename="(franka_description/[^"]+)"', lambda m: f'filename="{src.parent / m.group(1)}"', body)
    body = re.sub(r'filename="([^"]+/visual/[^"]+\.glb)"', lambda m: f'filename="{decimated_visual(m.group(1))}"', body)
    return _strip_dynamics(body)


def _strip_dynamics(urdf: str) -> str:
    """Drop the real robot's joint friction terms, which neither SAPIEN nor pytorch_kinematics read."""
    return re.sub(r"<dynamics [^>]*/>", "", urdf)


def _flange_pose(qpos: np.ndarray) -> sapien.Pose:
    """Pose of panda_link8 in the robot base frame, by forward kinematics on the stock URDF."""
    import pytorch_kinematics as pk
    import torch

    urdf = (Path(PACKAGE_ASSET_DIR) / "robots" / "panda" / "panda_stick.urdf").read_text()
    chain = pk.build_serial_chain_from_urdf(_strip_dynamics(urdf).encode(), "panda_link8").to(dtype=torch.float64)
    m = chain.forward_kinematics(torch.tensor(qpos[None], dtype=torch.float64)).get_matrix()[0].numpy()
    return sapien.Pose(m)


def _inertial(mass: float) -> str:
    i = mass * 0.01
    return (f'<inertial><origin xyz="0 0 0"/><mass value="{mass}"/>'
            f'<inertia ixx="{i}" ixy="0" ixz="0" iyy="{i}" iyz="0" izz="{i}"/></inertial>')


def _tool_urdf(tool: str, base: sapien.Pose, qpos: np.ndarray, tool_world: np.ndarray) -> str:
    flange_world = base * _flange_pose(qpos)
    tool_pose = sapien.Pose(tool_world)  # identity orientation in the world at rest
    joint = flange_world.inv() * tool_pose  # tool frame in the flange frame
    rpy = Rotation.from_quat(joint.q, scalar_first=True).as_euler("xyz")
    flange_in_tool = (tool_pose.inv() * flange_world).p
    if tool == "wok":
        handle_start = np.array([0.0, WOK.rim_radius + WOK.lip_width, -0.004])
        boxes = WOK.boxes() + [_beam("handle", handle_start, flange_in_tool, 0.025, 0.012)]
        mass = WOK.mass
    else:
        boxes = SPATULA.boxes(flange_in_tool)
        mass = SPATULA.mass
    return f"""<?xml version="1.0"?>
<robot name="panda_{tool}">
{_panda_arm_urdf_body()}
  <joint name="{tool}_mount" type="fixed">
    <origin xyz="{joint.p[0]:.6f} {joint.p[1]:.6f} {joint.p[2]:.6f}" rpy="{rpy[0]:.6f} {rpy[1]:.6f} {rpy[2]:.6f}"/>
    <parent link="panda_link8"/>
    <child link="{tool}_frame"/>
  </joint>
  <link name="{tool}_frame">
    {_inertial(mass)}
{box_urdf(boxes)}
  </link>
</robot>
"""


@functools.lru_cache(maxsize=2)
def tool_length(tool: str) -> float:
    """[m] How far the tool frame's origin (the wok's rim centre, the spatula's blade centre) lies from where the
    arm holds the tool (its flange, at the handle's end), as the URDF builds it."""
    base, qpos, rest = {"wok": (LEFT_BASE, LEFT_REST_QPOS, WOK_REST_POSITION),
                        "spatula": (RIGHT_BASE, RIGHT_REST_QPOS, SPATULA_REST_POSITION)}[tool]
    return float(np.linalg.norm((sapien.Pose(rest).inv() * base * _flange_pose(qpos)).p))


@functools.lru_cache(maxsize=1)
@functools.lru_cache(maxsize=1)  # read on every control step (the blade band, the bowl frame)
def spatula_blade_corners() -> np.ndarray:
    """(8, 3) corners of the spatula's blade box in the spatula frame, as the URDF builds it (read-only)."""
    flange_in_tool = (sapien.Pose(SPATULA_REST_POSITION).inv() * RIGHT_BASE * _flange_pose(RIGHT_REST_QPOS)).p
    blade = next(b for b in SPATULA.boxes(flange_in_tool) if b.name == "blade")
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))
    corners = Rotation.from_euler("xyz", blade.rpy).apply(signs * np.array(blade.size) / 2) + np.array(blade.xyz)
    corners.setflags(write=False)
    return corners


def blade_resting_height(x: float, y: float, blade: Rotation) -> float:
    """Blade-centre height (wok frame) at which the blade, centred over (x, y) and turned by `blade` in the wok
    frame, first meets the bowl's inner sphere as it comes down: the highest of its corners' meeting heights."""
    corners = blade.apply(spatula_blade_corners())
    r2 = np.minimum((x + corners[:, 0])**2 + (y + corners[:, 1])**2, WOK.rim_radius**2)
    return float(np.max(WOK.sphere_centre_z - np.sqrt(WOK.sphere_radius**2 - r2) - corners[:, 2]))


def blade_meeting_heights(local):
    """(..., 6) spatula poses in the wok's frame (torch or numpy) -> (...,) the blade-centre height at which each
    blade, over its (x, y) and turned as it is, first meets the bowl's inner sphere (`blade_resting_height`,
    batched)."""
    from .poses import _library, rpy_to_matrix

    xp = _library(local)
    corners = spatula_blade_corners()
    corners = torch.as_tensor(corners.copy(), dtype=local.dtype, device=local.device) if xp is torch else corners
    turned = (rpy_to_matrix(local[..., 3:6])[..., None, :, :] @ corners[:, :, None])[..., 0]  # (..., 8, 3)
    r2 = xp.clip((local[..., None, 0] + turned[..., 0]) ** 2 + (local[..., None, 1] + turned[..., 1]) ** 2,
                 None, WOK.rim_radius ** 2)
    meets = WOK.sphere_centre_z - xp.sqrt(WOK.sphere_radius ** 2 - r2) - turned[..., 2]
    return xp.amax(meets, -1)


def to_bowl_frame(local):
    """(..., 6) spatula poses in the wok's frame -> the same with z replaced by the blade's height above where it
    first meets the bowl (`blade_meeting_heights`; < 0 pressed into it): the follower's `follower_frame="bowl"`."""
    return _with_z(local, local[..., 2] - blade_meeting_heights(local))


def from_bowl_frame(bowl):
    """The inverse of `to_bowl_frame`: the height above the bowl -> the wok frame's z (the meeting height reads
    x, y and the turn, which the bowl frame keeps as they are)."""
    return _with_z(bowl, bowl[..., 2] + blade_meeting_heights(bowl))


def _with_z(pose, z):
    from .poses import _library

    return _library(pose).concatenate([pose[..., :2], z[..., None], pose[..., 3:]], -1)


def _in_wok_frame(wok: np.ndarray, spatula: np.ndarray) -> tuple[Rotation, np.ndarray, Rotation]:
    wok_rot = Rotation.from_euler("xyz", wok[3:6])
    return wok_rot, wok_rot.inv().apply(spatula[:3] - wok[:3]), wok_rot.inv() * Rotation.from_euler("xyz", spatula[3:6])


def blade_height_above_bowl(wok: np.ndarray, spatula: np.ndarray) -> float:
    """How far the spatula pose (6,) sits above the height where its blade first meets the bowl, along the wok's
    z axis, under the wok pose (6,) (both world frame; below the bowl's surface: negative)."""
    _, local, turn = _in_wok_frame(wok, spatula)
    return float(local[2] - blade_resting_height(local[0], local[1], turn))


def blade_height_clipped(wok: np.ndarray, spatula: np.ndarray, low: float, high: float) -> tuple[np.ndarray, float]:
    """The spatula pose (6,), world frame, moved along the wok's z axis so that its blade's height above its first
    contact with the bowl under the wok pose (6,) lies within [low, high]; unchanged where it does. The blade's
    place and turn in the wok frame are kept. Also how far it moved [m] along the wok's z axis: > 0 raised (the
    blade was under `low`), < 0 lowered, 0 where it was within."""
    wok_rot, local, turn = _in_wok_frame(wok, spatula)
    meet = blade_resting_height(local[0], local[1], turn)
    z = float(np.clip(local[2], meet + low, meet + high))
    if z == local[2]:
        return spatula, 0.0
    move = z - float(local[2])
    local[2] = z
    return np.concatenate([wok[:3] + wok_rot.apply(local), spatula[3:6]]), move


def _beam(name: str, start: np.ndarray, end: np.ndarray, width: float, height: float):
    """A box from `start` to `end` (used for the wok handle and its mounting arm)."""
    d = end - start
    y = d / np.linalg.norm(d)
    x = np.cross(y, [0.0, 0.0, 1.0])
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-6 else np.array([1.0, 0.0, 0.0])
    rot = np.stack([x, y, np.cross(x, y)], axis=1)
    return Box(name, tuple((start + end) / 2), tuple(Rotation.from_matrix(rot).as_euler("xyz")),
               (width, float(np.linalg.norm(d)), height), WOOD)


def _srdf(tool: str) -> str:
    pairs = [(f"panda_link{i}", f"panda_link{j}") for i in range(8) for j in range(i + 1, 8) if j - i <= 2]
    pairs += [("panda_link5", f"{tool}_frame"), ("panda_link6", f"{tool}_frame"), ("panda_link7", f"{tool}_frame")]
    rows = "\n".join(f'  <disable_collisions link1="{a}" link2="{b}" reason="Adjacent"/>' for a, b in pairs)
    return f'<?xml version="1.0"?>\n<robot name="panda_{tool}">\n{rows}\n</robot>\n'


def tool_urdf_path(tool: str) -> str:
    """The cached URDF of the arm holding `tool`, with the visual meshes `render_meshes` draws now."""
    return _tool_urdf_path(tool, drawn_full_arms())


@functools.lru_cache(maxsize=4)
def _tool_urdf_path(tool: str, full_arms: bool) -> str:
    """Made once per tool and visual detail (`full_arms`, the key: the URDF names other meshes): every reset
    builds the arms, and the URDF's text takes forward kinematics and a hash of every visual mesh."""
    base, qpos, world = ((LEFT_BASE, LEFT_REST_QPOS, WOK_REST_POSITION) if tool == "wok"
                         else (RIGHT_BASE, RIGHT_REST_QPOS, SPATULA_REST_POSITION))
    text = _tool_urdf(tool, base, qpos, world)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = CACHE / f"panda_{tool}_{digest}.urdf"
    if not path.exists():
        atomic_write(path, text)
        atomic_write(path.with_suffix(".srdf"), _srdf(tool))
    return str(path)


class _PandaTool(BaseAgent):
    """A Panda whose end-effector link is a rigidly mounted tool. Subclasses set uid/urdf/tool link."""

    tool: str  # "wok" or "spatula"
    tool_link_name: str
    # Cookware steel is oiled: low friction, no bounce (PhysX averages it with the content's friction).
    urdf_config = dict(_materials=dict(oiled_steel=dict(static_friction=0.05, dynamic_friction=0.05, restitution=0.0)),
                       link=dict(wok_frame=dict(material="oiled_steel"), spatula_frame=dict(material="oiled_steel")))
    # Stiff joint PD (an impedance-controlled Panda in the paper) so the fast stir-fry motion is tracked
    # within a few mm (docs/results.md, "Task physics": the measured tracking error).
    arm_stiffness = 1e4
    arm_damping = 1.5e2
    arm_force_limit = 300
    # The compliant mode (`pd_ee_pose_compliant`): joint gains of an arm that yields to contact, with velocity
    # and inertial feed-forward so it still tracks in free space. None: the arm keeps its stiff gains there too.
    compliant_stiffness: float | None = None
    compliant_damping: float | None = None
    compliant_force_limit: float | None = None

    @property
    def urdf_path(self) -> str:
        """Read as the arm is built, so that the visual meshes follow `render_meshes.full_detail`."""
        return tool_urdf_path(self.tool)

    @property
    def _controller_configs(self):
        pd_joint_pos = PDJointPosControllerConfig(
            ARM_JOINTS, lower=None, upper=None, stiffness=self.arm_stiffness, damping=self.arm_damping,
            force_limit=self.arm_force_limit, normalize_action=False)
        # Absolute tool pose in the robot root frame (the env converts its world-frame 12-D action to this):
        # ManiSkill's pd_ee_pose with its pose arithmetic done by SAPIEN poses on CPU (stirfry_tasks.controllers).
        pd_ee_pose = ToolPoseControllerConfig(
            ARM_JOINTS, pos_lower=-2.0, pos_upper=2.0, rot_lower=-2 * np.pi, rot_upper=2 * np.pi,
            stiffness=self.arm_stiffness, damping=self.arm_damping, force_limit=self.arm_force_limit,
            ee_link=self.tool_link_name, urdf_path=self.urdf_path, use_delta=False, normalize_action=False)
        if self.compliant_stiffness is None:
            compliant = pd_ee_pose
        else:
            compliant = dataclasses.replace(pd_ee_pose, stiffness=self.compliant_stiffness, damping=self.compliant_damping,
                                            force_limit=self.compliant_force_limit, feedforward=True)
        return deepcopy_dict(dict(pd_ee_pose=dict(arm=pd_ee_pose), pd_ee_pose_compliant=dict(arm=compliant),
                                  pd_joint_pos=dict(arm=pd_joint_pos)))

    def set_action(self, action):
        """ManiSkill's, with its CPU NaN check done in torch: numpy's on a tensor is slower and warns every step."""
        if not self.scene.gpu_sim_enabled and torch.isnan(torch.as_tensor(action)).any():
            raise ValueError(f"{self.uid}: the action contains NaN: {action}")
        self.controller.set_action(action)

    tool_contact_offset = 0.002  # m: a speculative margin on the tool's shapes only, against tunnelling

    def _after_init(self):
        self.tool = sapien_utils.get_obj_by_name(self.robot.get_links(), self.tool_link_name)
        self.tcp = self.tool
        # PhysX generates a contact once two shapes are closer than the sum of their contact offsets. The
        # scene-wide offset is tiny (it dominates the particle cost); the tools get a larger one so that fast
        # particles meet the wok wall a step before they could pass it.
        for body in self.tool._bodies:
            for shape in body.get_collision_shapes():
                shape.set_contact_offset(self.tool_contact_offset)


@register_agent()
class PandaWok(_PandaTool):
    uid = "panda_wok"
    tool = "wok"
    tool_link_name = "wok_frame"
    keyframes = dict(rest=Keyframe(qpos=LEFT_REST_QPOS, pose=LEFT_BASE))


@register_agent()
class PandaSpatula(_PandaTool):
    uid = "panda_spatula"
    tool = "spatula"
    tool_link_name = "spatula_frame"
    keyframes = dict(rest=Keyframe(qpos=RIGHT_REST_QPOS, pose=RIGHT_BASE))
    # pd_ee_pose_compliant, chosen by measurement against the goals of tracking in free space and resting
    # lightly on the bowl (docs/results.md, "Compliant spatula"). Joint torques are capped.
    compliant_stiffness = 1000.0  # N m / rad
    compliant_damping = 200.0     # N m s / rad, on the velocity error (the targets' velocity is fed forward)
    compliant_force_limit = 60.0  # N m
