"""StirFry-v1 simulation speed against two baselines measured in the same process, in alternating rounds.

Rows: StirFry-v1 (state obs, no rendering) at 100 / 300 / 1000 particles, StirFry-v1 at 300 particles with
the top camera on (rgb obs, a frame every step), the same through `TaskRollout` with the camera at the
rollouts' 10 Hz (what datasets, evaluation and the closed loop step; its frame rendered beside the step and read
after the next step, as datasets record, or at its step, as the closed loop reads; and the baseline, rendered
within its step), ManiSkill's TwoRobotPickCube-v1
(state obs), and the physics floor: the same
wok and 300 particles in a bare SAPIEN scene with no robots, IK, cohesion or task logic, the wok moved
kinematically along the same scripted motion, at the same physics step and substeps per control step.

Every env is built first; then each round steps every row for `--steps` control steps, so a slow spell of
this shared machine hits all rows alike. A row's rate and its ratio to the bare physics are the medians over
the rounds. A last pass times the parts of one StirFry-v1 300
control step (physics, cohesion, the arms' controllers, evaluate()) by wrapping those public methods, and a
last set of alternating rounds times the physics alone where it goes: the bare wok and particles, the same with the
wok an articulation link, the same with the wok a body of its own held at the chain's end by a stiff joint (the
lever: its contacts rigid-body contacts), StirFry-v1's scene step, and the same with the spatula's collision shapes
off, every row over the same steps of the motion.

Writes benchmarks/results/sim_speed.json.   Usage: python benchmarks/sim_speed.py [--steps 50] [--rounds 6]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path

import gymnasium as gym
import numpy as np
import sapien
import torch
from bench_common import save_result
from scipy.spatial.transform import Rotation

import mani_skill.envs  # noqa: F401  registers TwoRobotPickCube-v1
import stirfry_tasks
from mani_skill.agents.multi_agent import MultiAgent
from mani_skill.envs.scene import ManiSkillScene
from stirfry_tasks.agents import WOK, WOK_REST_POSITION
from stirfry_tasks.content import ContentParams, Particles
from stirfry_tasks.motions import scripted_stir_fry
from stirfry_tasks.poses import rpy_to_matrix
from stirfry_tasks.rollout import TaskRollout, torch_threads
from stirfry_tasks.spec import CAMERA_HZ, CAMERA_SIZE

RESULTS = Path(__file__).parent / "results" / "sim_speed.json"
BARE = "bare SAPIEN: wok + 300 particles, no robots"
THROUGH = f"StirFry-v1 300 particles through TaskRollout, top camera at {CAMERA_HZ} Hz"
WITHIN_STEP = f"{THROUGH}, the frame rendered within its step (baseline: before it rendered beside the step)"
GOAL_STEPS_PER_S = 100  # 2x real time at 50 Hz control
GOAL_RATIO = 0.4


class EnvRow:
    """An env stepped along a fixed action sequence, `steps` at a time, wrapping around with a reset."""

    def __init__(self, env_id: str = "StirFry-v1", **kwargs):
        self.env = gym.make(env_id, render_backend="cpu", **kwargs)
        self.env.reset(seed=0)
        if env_id == "StirFry-v1":
            self.actions = list(scripted_stir_fry(n_cycles=8)[0][:400])
        else:
            self.env.action_space.seed(0)  # a Dict space (one entry per robot)
            self.actions = [self.env.action_space.sample() for _ in range(400)]
        self.t = 0

    def reset(self) -> None:
        """The env reset and the motion from its start."""
        self.env.reset(seed=0)
        self.t = 0

    def step(self, action) -> None:
        self.env.step(action)

    def run(self, steps: int) -> float:
        elapsed = 0.0
        for _ in range(steps):
            if self.t == len(self.actions):
                self.reset()
            start = time.perf_counter()
            self.step(self.actions[self.t])
            elapsed += time.perf_counter() - start
            self.t += 1
        return elapsed


class RolloutRow(EnvRow):
    """StirFry-v1 through `TaskRollout`, the top camera at its 10 Hz (a frame every fifth control step), each frame's
    image read as a caller reads it: `read="next_step"` after the next step (as `stirfry-data` records: the frame of
    the observation before action t goes out once action t is stepped), `"at_step"` as soon as its step returns (as
    the closed loop and `stirfry-eval` read it). `render_beside=False`: the frame rendered and read back within its
    step (the baseline: TaskRollout before it rendered beside the step). A round ends with its last frame read. One
    torch thread, as the suite's commands run their rollouts."""

    def __init__(self, num_particles: int = 300, read: str = "next_step", render_beside: bool = True):
        self.rollout = TaskRollout(num_particles=num_particles, camera_hz=CAMERA_HZ, max_episode_steps=10_000,
                                   render_beside=render_beside)
        self.rollout.reset(seed=0)
        self.env = self.rollout.env
        self.actions = list(scripted_stir_fry(n_cycles=8)[0][:400])
        self.read, self.unread, self.t = read, None, 0

    def reset(self) -> None:
        self.rollout.reset(seed=0)
        self.unread, self.t = None, 0

    def step(self, action) -> None:
        obs, _ = self.rollout.step(action)
        if self.read == "next_step" and self.unread is not None:
            self.unread.image
        self.unread = obs if obs.new_frame else None
        if self.read == "at_step" and obs.new_frame:
            obs.image

    @torch_threads(1)  # as stirfry-eval's episodes and stirfry-data's run their rollouts
    def run(self, steps: int) -> float:
        elapsed = super().run(steps)
        start = time.perf_counter()
        if self.unread is not None:
            self.unread.image
        return elapsed + time.perf_counter() - start


class BarePhysicsRow:
    """Wok (kinematic, same boxes) + particles in a plain SAPIEN scene: the floor for StirFry-v1's physics.
    `wok`: "kinematic", or "link": the wok is instead the last link of a fixed-base chain of three prismatic and
    three revolute joints driven to the same poses (an articulation, as the Panda holds it), so every particle-wok
    contact is an articulation contact; or "jointed": the wok a rigid body of its own, held at the same chain's
    end by a stiff D6 drive (a joint, not a link), so its contacts are rigid-body contacts again. Like `EnvRow`,
    it wraps around the motion with a reset: the particles back at rest in the wok, the wok at its first pose
    (a wok jumping back to its first pose would throw the particles out, and a floor without them is no floor)."""

    def __init__(self, num_particles: int = 300, wok: str = "kinematic"):
        cfg = stirfry_tasks.StirFryEnv._default_sim_config.fget(None)
        sc = cfg.scene_config
        sapien.physx.set_scene_config(
            gravity=sc.gravity, bounce_threshold=sc.bounce_threshold, enable_pcm=sc.enable_pcm,
            enable_tgs=sc.enable_tgs, enable_ccd=sc.enable_ccd, enable_enhanced_determinism=False,
            enable_friction_every_iteration=sc.enable_friction_every_iteration, cpu_workers=0)
        sapien.physx.set_shape_config(contact_offset=sc.contact_offset, rest_offset=sc.rest_offset)
        sapien.physx.set_body_config(solver_position_iterations=sc.solver_position_iterations,
                                     solver_velocity_iterations=sc.solver_velocity_iterations)
        self.scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])  # physics only: no renderer to share
        self.scene.set_timestep(1.0 / cfg.sim_freq)
        self.substeps = cfg.sim_freq // cfg.control_freq
        self.mode = wok
        left = scripted_stir_fry(n_cycles=8)[0][:400, :6]
        self.poses = [sapien.Pose(x[:3], _quat_from_matrix(rpy_to_matrix(torch.tensor(x[3:6])).numpy())) for x in left]
        self.wok = None
        if wok == "kinematic":
            wok_builder = _with_wok_boxes(self.scene.create_actor_builder())
            wok_builder.set_physx_body_type("kinematic")
            self.wok = wok_builder.build(name="wok").find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
        else:
            self.chain = _driven_wok_chain(self.scene, wok_on_link=wok == "link")
            # the chain's joints: x, y, z, then yaw, pitch, roll (R = Rz Ry Rx, rpy_to_matrix's convention)
            self.targets = [np.concatenate([x[:3], x[5:2:-1]]) for x in left]
            if wok == "jointed":
                self.wok = _wok_on_a_drive(self.scene, self.chain.get_links()[-1])
        params = ContentParams.sample("rice", np.random.default_rng(0))
        material = sapien.physx.PhysxMaterial(params.friction, params.friction, 0.05)
        r = params.radius
        grid = np.stack(np.meshgrid(*[np.arange(-0.1, 0.1, 2.05 * r)] * 2, np.arange(-WOK.depth + r, 0.1, 2.05 * r),
                                    indexing="ij"), -1).reshape(-1, 3)
        grid = grid[np.linalg.norm(grid - [0, 0, WOK.sphere_centre_z], axis=1) < WOK.sphere_radius - 1.3 * r]
        grid = grid[np.argsort(grid[:, 2], kind="stable")][:num_particles]
        self.particles = []
        for p in grid:
            b = self.scene.create_actor_builder()
            b.add_sphere_collision(radius=r, material=material, density=params.density)
            b.set_initial_pose(sapien.Pose(p + WOK_REST_POSITION))
            self.particles.append(b.build().find_component_by_type(sapien.physx.PhysxRigidDynamicComponent))
        self.rest = [body.entity_pose for body in self.particles]
        self.reset()

    def reset(self) -> None:
        """The particles at rest in the wok and the wok at the motion's first pose, everything still."""
        if self.mode == "kinematic":
            self.wok.entity.set_pose(self.poses[0])
        else:
            self.chain.set_qpos(self.targets[0])
            self.chain.set_qvel(np.zeros(self.chain.dof))
            if self.mode == "jointed":
                self.wok.entity.set_pose(self.chain.get_links()[-1].entity_pose)
        for body, pose in zip(self.particles, self.rest):
            body.entity.set_pose(pose)
        for body in self.particles + ([self.wok] if self.mode == "jointed" else []):
            body.set_linear_velocity(np.zeros(3))
            body.set_angular_velocity(np.zeros(3))
        self.t = 0

    def run(self, steps: int) -> float:
        elapsed = 0.0
        for _ in range(steps):
            if self.t == len(self.poses):
                self.reset()
            start = time.perf_counter()
            if self.mode != "kinematic":
                for joint, target in zip(self.chain.get_active_joints(), self.targets[self.t]):
                    joint.set_drive_target(float(target))
            for _ in range(self.substeps):
                if self.mode == "kinematic":
                    self.wok.set_kinematic_target(self.poses[self.t])
                self.scene.step()
            elapsed += time.perf_counter() - start
            self.t += 1
        return elapsed


def _with_wok_boxes(builder):
    """`builder` (an actor's or a link's) with the wok's collision boxes added."""
    for box in WOK.boxes():
        builder.add_box_collision(sapien.Pose(box.xyz, _quat(box.rpy)), half_size=np.array(box.size) / 2)
    return builder


def _wok_on_a_drive(scene: sapien.Scene, end) -> sapien.physx.PhysxRigidDynamicComponent:
    """The wok's boxes on a rigid body of 1 kg (the chain's wok link's mass), held at the link `end` by a D6
    drive: stiff springs on its position and its orientation (SAPIEN's drive limits of zero range do not lock
    the rotation; the drive does)."""
    builder = _with_wok_boxes(scene.create_actor_builder())
    builder.set_mass_and_inertia(1.0, sapien.Pose(), [1e-2] * 3)
    wok = builder.build(name="wok")
    body = wok.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
    drive = sapien.physx.PhysxDriveComponent(body)
    drive.set_parent(end)
    for axis in (drive.set_limit_x, drive.set_limit_y, drive.set_limit_z):
        axis(0, 0)
    drive.set_drive_property_slerp(1e5, 1e3)
    wok.add_component(drive)
    return body


def _driven_wok_chain(scene: sapien.Scene, wok_on_link: bool = True):
    """A fixed-base articulation: prismatic x, y, z, then revolute about z, y, x, the wok's boxes on its last link
    (1 kg, as light links between; `wok_on_link` False: a light last link, the wok held elsewhere), every joint
    driven stiffly to its target."""
    axis = {"x": np.array([1.0, 0, 0, 0]), "y": Rotation.from_euler("z", 90, degrees=True).as_quat(scalar_first=True),
            "z": Rotation.from_euler("y", -90, degrees=True).as_quat(scalar_first=True)}  # a joint moves along its x
    builder = scene.create_articulation_builder()
    links = [builder.create_link_builder()]
    for name, kind in (("x", "prismatic"), ("y", "prismatic"), ("z", "prismatic"),
                       ("z", "revolute"), ("y", "revolute"), ("x", "revolute")):
        link = builder.create_link_builder(links[-1])
        frame = sapien.Pose(q=axis[name])
        link.set_joint_properties(kind, [[-10.0, 10.0]] if kind == "prismatic" else [[-np.inf, np.inf]], frame, frame, 0.0, 0.0)
        link.set_mass_and_inertia(0.1, sapien.Pose(), [1e-3] * 3)
        links.append(link)
    if wok_on_link:
        _with_wok_boxes(links[-1]).set_mass_and_inertia(1.0, sapien.Pose(), [1e-2] * 3)
    chain = builder.build(fix_root_link=True)
    for joint in chain.get_active_joints():
        prismatic = joint.type.startswith("prismatic")
        joint.set_drive_properties(1e6 if prismatic else 1e5, 1e4 if prismatic else 1e3)
    return chain


def _quat(rpy) -> np.ndarray:
    return _quat_from_matrix(rpy_to_matrix(torch.tensor(rpy)).numpy())


def _quat_from_matrix(m: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(m).as_quat(scalar_first=True)


@contextmanager
def timed(parts: dict, owners: list[tuple[type, str, str]]):
    """Accumulate the wall time of each (class, method) into parts[label] while the block runs."""
    originals = []
    for cls, name, label in owners:
        original = getattr(cls, name)
        originals.append((cls, name, original))

        def wrapper(*args, _f=original, _label=label, **kwargs):
            start = time.perf_counter()
            try:
                return _f(*args, **kwargs)
            finally:
                parts[_label] += time.perf_counter() - start
        setattr(cls, name, wrapper)
    try:
        yield
    finally:
        for cls, name, original in originals:
            setattr(cls, name, original)


def breakdown(steps: int) -> dict:
    """Milliseconds per control step of StirFry-v1 at 300 particles, by part."""
    row = EnvRow(num_particles=300, obs_mode="state")
    row.run(20)
    parts: dict = defaultdict(float)
    env_cls = type(row.env.unwrapped)
    with timed(parts, [(ManiSkillScene, "step", "physics"), (Particles, "apply_cohesion", "cohesion"),
                       (MultiAgent, "set_action", "arms' controllers (IK + drive targets)"),
                       (env_cls, "evaluate", "evaluate()")]):
        total = row.run(steps)
    out = {label: round(1000 * t / steps, 2) for label, t in parts.items()}
    out["the rest (obs, reward, action checks, ManiSkill's step)"] = round(1000 * (total - sum(parts.values())) / steps, 2)
    out["total"] = round(1000 * total / steps, 2)
    row.env.close()
    return out


ARTICULATED = "the bare wok on a driven 6-joint chain (every particle-wok contact an articulation contact)"
JOINTED = "the bare wok held at the same chain's end by a stiff joint (its contacts rigid-body contacts)"
STIRFRY_PHYSICS = "StirFry-v1 300 particles: its physics (the scene's step)"
SPATULA_OFF = "the same with the spatula's collision shapes off (ablation: no blade in the food)"


def physics_attribution(bare: BarePhysicsRow, stirfry: EnvRow, steps: int, rounds: int) -> dict:
    """Milliseconds of physics per control step (median of alternating rounds): the bare wok and particles (`bare`),
    the same with the wok an articulation link, and with the wok a body held at that chain's end by a joint,
    StirFry-v1's scene step (`stirfry`, at 300 particles), and
    StirFry-v1's with the spatula's shapes off."""
    spatula_off = EnvRow(num_particles=300, obs_mode="state")
    for body in spatula_off.env.unwrapped.agent.agents[1].tool._bodies:
        for shape in body.get_collision_shapes():
            groups = shape.get_collision_groups()
            shape.set_collision_groups([0, 0, groups[2], groups[3]])  # collides with nothing
    rows = {BARE: bare, ARTICULATED: BarePhysicsRow(wok="link"), JOINTED: BarePhysicsRow(wok="jointed"),
            STIRFRY_PHYSICS: stirfry, SPATULA_OFF: spatula_off}
    times: dict = defaultdict(list)
    for row in (bare, stirfry):  # from the motion's start, as the fresh rows: every row times the same steps of it
        row.reset()
    for row in rows.values():
        row.run(5)
    for _ in range(rounds):
        for name, row in rows.items():
            if isinstance(row, BarePhysicsRow):
                times[name].append(row.run(steps))
                continue
            parts: dict = defaultdict(float)
            with timed(parts, [(ManiSkillScene, "step", "physics")]):
                row.run(steps)
            times[name].append(parts["physics"])
    spatula_off.env.close()
    return {name: round(1000 * statistics.median(t) / steps, 2) for name, t in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=50, help="control steps per row per round")
    parser.add_argument("--rounds", type=int, default=6, help="alternating rounds over all rows")
    args = parser.parse_args()
    control_freq = stirfry_tasks.CONTROL_FREQ
    camera = CAMERA_SIZE
    rows = {BARE: BarePhysicsRow()}
    for n in (100, 300, 1000):
        rows[f"StirFry-v1 {n} particles"] = EnvRow(num_particles=n, obs_mode="state")
    rows[f"StirFry-v1 300 particles + top camera (rgb {camera}x{camera})"] = EnvRow(num_particles=300, obs_mode="rgb")
    rows[f"{THROUGH}, each frame read after the next step (as stirfry-data records it)"] = RolloutRow(300)
    rows[f"{THROUGH}, each frame read at its step (as the closed loop reads it)"] = RolloutRow(300, read="at_step")
    rows[WITHIN_STEP] = RolloutRow(300, render_beside=False)
    rows["TwoRobotPickCube-v1 (ManiSkill baseline)"] = EnvRow("TwoRobotPickCube-v1", obs_mode="state")
    for row in rows.values():  # warm up: first steps allocate
        row.run(5)
    times: dict = defaultdict(list)
    for r in range(args.rounds):
        for name, row in rows.items():
            times[name].append(row.run(args.steps))
        print(f"round {r + 1}/{args.rounds}: StirFry-v1 300 at {args.steps / times['StirFry-v1 300 particles'][-1]:.1f} "
              f"steps/s, bare physics at {args.steps / times[BARE][-1]:.1f}", flush=True)
    table = {}
    for name, t in times.items():
        rate = statistics.median(args.steps / x for x in t)
        ratio = statistics.median(b / x for b, x in zip(times[BARE], t))
        table[name] = dict(steps_per_s=round(rate, 1), sim_s_per_wall_s=round(rate / control_freq, 2),
                           ratio_to_bare_physics=round(ratio, 3))
        if "through TaskRollout" in name:  # against the frame rendered within its step, in the same rounds
            table[name]["ratio_to_frame_within_step"] = round(statistics.median(
                b / x for b, x in zip(times[WITHIN_STEP], t)), 3)
    parts = breakdown(args.steps * 2)
    physics = physics_attribution(rows[BARE], rows["StirFry-v1 300 particles"], args.steps, args.rounds)
    result = dict(control_freq_hz=control_freq, sim_freq_hz=stirfry_tasks.SIM_FREQ, steps_per_round=args.steps,
                  rounds=args.rounds, goal_steps_per_s=GOAL_STEPS_PER_S, goal_ratio_to_bare_physics=GOAL_RATIO,
                  machine=f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads (1 for the TaskRollout rows)",
                  rows=table, breakdown_ms_per_step=parts,
                  physics_ms_per_step=physics)
    print(f"{'row':<55}{'steps/s':>9}{'sim s/wall s':>14}{'vs bare':>9}")
    for name, row in table.items():
        print(f"{name:<55}{row['steps_per_s']:>9}{row['sim_s_per_wall_s']:>14}{row['ratio_to_bare_physics']:>9}")
    save_result(RESULTS, result)


if __name__ == "__main__":
    main()
