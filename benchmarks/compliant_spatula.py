"""The compliant spatula (`pd_ee_pose_compliant`) against the stiff arm (`pd_ee_pose`), and without its feed-forward.

Three measures per arm setting:
- free space: a demonstration's spatula lifted 12 cm out of the wok (ramped in over 1 s), position tracking
  RMS / max of the achieved pose against the command (after the ramp);
- in the food: the same demonstration as recorded, its spatula-wok contact share and peak force;
- the press: a still wok, the blade lowered beside the content until 1 cm below where it first meets the
  bowl; the force it then rests with, and how far below that first contact it ends.

Writes benchmarks/results/compliant_spatula.json.   Usage: python benchmarks/compliant_spatula.py [--cycles 3]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
from bench_common import save_result

import stirfry_tasks  # noqa: F401  registers StirFry-v1
from stirfry_datasets import demonstrator
from stirfry_tasks.agents import PandaSpatula
from stirfry_tasks.motions import press_into_bowl

RESULTS = Path(__file__).parent / "results" / "compliant_spatula.json"
SETTINGS = {  # name -> (control mode, feed-forward on)
    "stiff (pd_ee_pose)": ("pd_ee_pose", False),
    "compliant (pd_ee_pose_compliant)": ("pd_ee_pose_compliant", True),
    "compliant without feed-forward": ("pd_ee_pose_compliant", False),
}


def make(mode: str, particles: int):
    return gym.make("StirFry-v1", render_backend="cpu", num_particles=particles, obs_mode="state", control_mode=mode)


def reset(env, seed: int, feedforward: bool) -> None:
    """Reset (which rebuilds the arms on CPU), then switch the spatula's feed-forward as the row asks."""
    env.reset(seed=seed)
    arm = env.unwrapped.right_agent.controller.controllers["arm"]
    if hasattr(arm.config, "feedforward") and env.unwrapped.control_mode_name == "pd_ee_pose_compliant":
        arm.config.feedforward = feedforward


def follow(env, feedforward: bool, actions: np.ndarray, skip: int) -> dict:
    reset(env, 0, feedforward)
    errors, forces = [], []
    for t, a in enumerate(actions):
        *_, info = env.step(a)
        if t >= skip:
            errors.append(np.linalg.norm(info["tool_poses"][0, 6:9].numpy() - a[6:9]))
        forces.append(info["spatula_wok_force"].item())
    errors, forces = np.array(errors), np.array(forces)
    return dict(tracking_mm_rms=round(float(np.sqrt((errors ** 2).mean()) * 1000), 2),
                tracking_mm_max=round(float(errors.max() * 1000), 2),
                contact_share=round(float((forces > 0).mean()), 3), peak_force_N=round(float(forces.max()), 1))


def press(env, feedforward: bool, depth: float = 0.01) -> dict:
    reset(env, 1, feedforward)
    actions, meet = press_into_bowl(depth)
    forces = []
    for action in actions:
        *_, info = env.step(action)
        forces.append(info["spatula_wok_force"].item())
    return dict(resting_force_N=round(float(np.mean(forces[-20:])), 1), peak_force_N=round(float(max(forces)), 1),
                below_first_contact_mm=round(float((meet - info["tool_poses"][0, 8].item()) * 1000), 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=3)
    args = parser.parse_args()
    demo = np.array(demonstrator.sample_demo(0, n_cycles=args.cycles).actions)
    lifted = demo.copy()
    lifted[:, 8] += 0.12 * np.clip(np.arange(len(lifted)) / 50, 0, 1)
    rows = {}
    for name, (mode, feedforward) in SETTINGS.items():
        env = make(mode, 100)
        rows[name] = dict(free_space=follow(env, feedforward, lifted, skip=60),
                          in_food=follow(env, feedforward, demo, skip=0),
                          press_1cm=press(make(mode, 1), feedforward))
        print(name, rows[name], flush=True)
    save_result(RESULTS, dict(demo="demonstrator.sample_demo(0)", cycles=args.cycles, particles=100,
                              compliant_gains=dict(stiffness=PandaSpatula.compliant_stiffness,
                                                   damping=PandaSpatula.compliant_damping,
                                                   force_limit=PandaSpatula.compliant_force_limit),
                              goals=dict(free_space_mm_rms=3.0, press_force_N=15.0), rows=rows))


if __name__ == "__main__":
    main()
