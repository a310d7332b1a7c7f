"""How the commanded blade moves over the bowl: the policy's against the demonstrator's, in the wok's frame.

The trained structured_transformer runs without a simulator (the commanded poses only) on its DMP leader's plan,
held at three pushes across the closed loop's range (a blank camera: no feedback round moves it); the demonstrator's noise-free response to the same wok
plan (`demonstrator.follower(noise=False)`) is the reference. Per phase of the plan: the blade's speed relative
to the wok (median, 95th percentile, maximum), its height above where it first meets the bowl, and the RMS
distance between the two blades, with the blade's height band on (the policy's default) and off, for each
checkpoint given (a follower in the wok's frame against one in the world frame). A blade that moves fast over
the bowl while resting on it strikes the bowl's facets: this is where the closed loop's spatula-wok force peaks
come from (docs/design.md, "Follower").
Writes benchmarks/results/blade_in_wok_frame.json.
Usage: python benchmarks/blade_in_wok_frame.py --policy outputs/bench_train_st/checkpoints/last/pretrained_model [more]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from bench_common import save_result
from stirfry_datasets.demonstrator import follower
from stirfry_eval.methods import load_policy
from stirfry_tasks.agents import blade_height_above_bowl
from stirfry_tasks.motions import PHASES, rest_poses
from stirfry_tasks.poses import pose_in_frame

RESULTS = Path(__file__).parent / "results" / "blade_in_wok_frame.json"
PUSHES = (-0.03, 0.0, 0.03)  # [m] the leader's push adjustment: the closed loop's first push, none, a raised one
CYCLES = 8


def commanded(policy, push: float) -> tuple[np.ndarray, np.ndarray]:
    """(T, 12) world poses the policy commands on its leader's plan held at `push`, and the plan's phases. The
    closed loop runs with `push` as its first push and a blank camera, so no round changes it."""
    policy.config.initial_push, policy.config.plan_cycles = push, CYCLES
    policy.reset()
    rest = np.concatenate(rest_poses())
    batch = {"observation.state": policy.state_normaliser.normalise(torch.as_tensor(rest), slice(None)).float()[None],
             "observation.images.top": torch.zeros(1, 3, 96, 96)}
    first = policy.select_action(batch)
    loop = policy.closed_loops[0]
    actions = [first] + [policy.select_action(batch) for _ in range(len(loop.plan) - 1)]
    assert not any(r.changed for r in loop.rounds)
    poses = policy.action_normaliser.unnormalise(torch.cat(actions).double(), slice(None)).numpy()
    return poses, loop.phase


def by_phase(values: np.ndarray, phase: np.ndarray, stats) -> dict:
    return {p: {k: round(float(f(values[phase == i])), 4) for k, f in stats.items()} for i, p in enumerate(PHASES)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, nargs="+",
                        help="structured_transformer checkpoints (pretrained_model folders)")
    args = parser.parse_args()
    speed_stats = dict(median=np.median, p95=lambda x: np.percentile(x, 95), max=np.max)
    height_stats = dict(p5=lambda x: np.percentile(x, 5), median=np.median, p95=lambda x: np.percentile(x, 95))
    rows = {}
    for path, band in ((path, band) for path in args.policy for band in (True, False)):
        policy, _, _ = load_policy(path, True, (("blade_band", band),))
        for push in PUSHES:
            poses, phase = commanded(policy, push)
            wok, spatula = poses[:, :6], poses[:, 6:]
            reference = follower(wok, phase, policy.leader.dt, None, noise=False)
            blade, ref = pose_in_frame(wok, spatula)[:, :3], pose_in_frame(wok, reference)[:, :3]
            speed = np.r_[0.0, np.linalg.norm(np.diff(blade, axis=0), axis=1) / policy.leader.dt]
            ref_speed = np.r_[0.0, np.linalg.norm(np.diff(ref, axis=0), axis=1) / policy.leader.dt]
            height = np.array([blade_height_above_bowl(w, s) for w, s in zip(wok, spatula)]) * 1000
            ref_height = np.array([blade_height_above_bowl(w, s) for w, s in zip(wok, reference)]) * 1000
            rms = {p: round(float(1000 * np.sqrt(np.mean(np.sum((blade - ref)[phase == i] ** 2, 1)))), 1)
                   for i, p in enumerate(PHASES)}
            frame = policy.config.follower_frame
            rows[f"follower in the {frame} frame, band {'on' if band else 'off'}, push {push:+.2f}"] = dict(
                policy=path, follower_frame=frame, blade_band=band, push_m=push, speed_m_s=by_phase(speed, phase, speed_stats),
                demonstrator_speed_m_s=by_phase(ref_speed, phase, speed_stats),
                height_mm=by_phase(height, phase, height_stats), demonstrator_height_mm=by_phase(ref_height, phase, height_stats),
                rms_to_demonstrator_mm=rms)
    save_result(RESULTS, dict(policies=args.policy, cycles=CYCLES, pushes=list(PUSHES), rows=rows))


if __name__ == "__main__":
    main()
