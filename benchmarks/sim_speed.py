"""StirFry-v1 simulation speed against two baselines measured in the same process.

Rows: StirFry-v1 (state obs, no rendering) at 100 / 300 / 1000 particles, StirFry-v1 at 300 particles with
the top camera on (rgb obs), ManiSkill's TwoRobotPickCube-v1 (state obs), and the physics floor: the same
wok and 300 particles in a bare SAPIEN scene with no robots, IK, cohesion or task logic, the wok moved
kinematically along the same scripted motion, at the same physics step and substeps per control step.

Reports control steps per wall second and simulated seconds per wall second; writes
benchmarks/results/sim_speed.json.   Usage: python benchmarks/sim_speed.py [--steps 150]
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import sapien
import torch
from bench_common import save_result

import mani_skill.envs  # noqa: F401  registers TwoRobotPickCube-v1
import stirfry_tasks
from stirfry_tasks.agents import WOK, WOK_REST_POSITION
from stirfry_tasks.content import ContentParams
from stirfry_tasks.motions import scripted_stir_fry
from stirfry_tasks.poses import rpy_to_matrix

RESULTS = Path(__file__).parent / "results" / "sim_speed.json"


def time_env(steps: int, env_id: str = "StirFry-v1", **kwargs) -> float:
    env = gym.make(env_id, render_backend="cpu", **kwargs)
    env.reset(seed=0)
    if env_id == "StirFry-v1":
        actions = scripted_stir_fry(n_cycles=8)[0][:steps]
    else:
        env.action_space.seed(0)  # a Dict space (one entry per robot)
        actions = [env.action_space.sample() for _ in range(steps)]
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    rate = len(actions) / (time.perf_counter() - start)
    env.close()
    return rate


def time_bare_physics(steps: int, num_particles: int = 300) -> float:
    """Wok (kinematic, same boxes) + particles in a plain SAPIEN scene: the floor for StirFry-v1's physics."""
    cfg = stirfry_tasks.StirFryEnv._default_sim_config.fget(None)
    sc = cfg.scene_config
    sapien.physx.set_scene_config(
        gravity=sc.gravity, bounce_threshold=sc.bounce_threshold, enable_pcm=sc.enable_pcm,
        enable_tgs=sc.enable_tgs, enable_ccd=sc.enable_ccd, enable_enhanced_determinism=False,
        enable_friction_every_iteration=sc.enable_friction_every_iteration, cpu_workers=0)
    sapien.physx.set_shape_config(contact_offset=sc.contact_offset, rest_offset=sc.rest_offset)
    sapien.physx.set_body_config(solver_position_iterations=sc.solver_position_iterations,
                                 solver_velocity_iterations=sc.solver_velocity_iterations)
    scene = sapien.Scene()
    scene.set_timestep(1.0 / cfg.sim_freq)
    substeps = cfg.sim_freq // cfg.control_freq
    wok_builder = scene.create_actor_builder()
    for box in WOK.boxes():
        wok_builder.add_box_collision(sapien.Pose(box.xyz, _quat(box.rpy)), half_size=np.array(box.size) / 2)
    wok_builder.set_physx_body_type("kinematic")
    wok = wok_builder.build(name="wok")
    params = ContentParams.sample("rice", np.random.default_rng(0))
    material = sapien.physx.PhysxMaterial(params.friction, params.friction, 0.05)
    r = params.radius
    grid = np.stack(np.meshgrid(*[np.arange(-0.1, 0.1, 2.05 * r)] * 2, np.arange(-WOK.depth + r, 0.1, 2.05 * r),
                                indexing="ij"), -1).reshape(-1, 3)
    grid = grid[np.linalg.norm(grid - [0, 0, WOK.sphere_centre_z], axis=1) < WOK.sphere_radius - 1.3 * r]
    grid = grid[np.argsort(grid[:, 2], kind="stable")][:num_particles]
    for p in grid:
        b = scene.create_actor_builder()
        b.add_sphere_collision(radius=r, material=material, density=params.density)
        b.set_initial_pose(sapien.Pose(p + WOK_REST_POSITION))
        b.build()
    left = scripted_stir_fry(n_cycles=8)[0][:steps, :6]
    poses = [sapien.Pose(x[:3], _quat_from_matrix(rpy_to_matrix(torch.tensor(x[3:6])).numpy())) for x in left]
    start = time.perf_counter()
    for pose in poses:
        for _ in range(substeps):
            wok.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent).set_kinematic_target(pose)
            scene.step()
    return len(poses) / (time.perf_counter() - start)


def _quat(rpy) -> np.ndarray:
    return _quat_from_matrix(rpy_to_matrix(torch.tensor(rpy)).numpy())


def _quat_from_matrix(m: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(m).as_quat(scalar_first=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=150, help="control steps per row (after reset)")
    args = parser.parse_args()
    control_freq = stirfry_tasks.CONTROL_FREQ
    rows = {}
    rows["bare SAPIEN: wok + 300 particles, no robots"] = time_bare_physics(args.steps)
    for n in (100, 300, 1000):
        rows[f"StirFry-v1 {n} particles"] = time_env(args.steps, num_particles=n, obs_mode="state")
    rows["StirFry-v1 300 particles + top camera (rgb 128x128)"] = time_env(args.steps, num_particles=300, obs_mode="rgb")
    rows["TwoRobotPickCube-v1 (ManiSkill baseline)"] = time_env(args.steps, env_id="TwoRobotPickCube-v1", obs_mode="state")
    floor = rows["bare SAPIEN: wok + 300 particles, no robots"]
    table = {name: dict(steps_per_s=round(rate, 1),
                        sim_s_per_wall_s=round(rate / control_freq, 2),
                        ratio_to_bare_physics=round(rate / floor, 3)) for name, rate in rows.items()}
    result = dict(control_freq_hz=control_freq, sim_freq_hz=stirfry_tasks.SIM_FREQ, steps_per_row=args.steps,
                  machine=f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads",
                  rows=table)
    print(f"{'row':<55}{'steps/s':>9}{'sim s/wall s':>14}{'vs bare':>9}")
    for name, row in table.items():
        print(f"{name:<55}{row['steps_per_s']:>9}{row['sim_s_per_wall_s']:>14}{row['ratio_to_bare_physics']:>9}")
    save_result(RESULTS, result)


if __name__ == "__main__":
    main()
