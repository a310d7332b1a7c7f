"""StirFry-v1 physics figures: content-dependent displacement spread and pose tracking error.

Runs the same scripted stir-fry motion (4 cycles, demo speed) for every content type over several seeds and
reports the per-cycle maximum relative displacement (mean, min, max), spill, and the tracking error of the
12-D pose controller (achieved vs commanded one control step earlier). A seed that spilled is rerun
`--perturbations` times with the commanded poses perturbed by 1e-6 (m, rad), to tell a spill the motion
causes from one at the edge of chaos (a spill in some of the perturbed runs, not all). Writes
benchmarks/results/task_physics.json.   Usage: python benchmarks/task_physics.py [--seeds 5]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from bench_common import save_result
from tqdm import tqdm

from stirfry_tasks.content import CONTENT_TYPES
from stirfry_tasks.motions import scripted_stir_fry
from stirfry_tasks.rollout import TaskRollout
from stirfry_tasks.spec import SPATULA, WOK

RESULTS = Path(__file__).parent / "results" / "task_physics.json"


def perturbed_spills(actions: np.ndarray, kind: str, seed: int, runs: int) -> dict:
    """Spilled particles of `runs` reruns of one seed, each with its commanded poses perturbed by N(0, 1e-6)."""
    spilled = []
    for k in tqdm(range(runs), desc=f"{kind} seed {seed}, perturbed", leave=False):
        noisy = actions + np.random.default_rng(k).normal(0.0, 1e-6, actions.shape)
        with TaskRollout(content=kind, camera_hz=None, max_episode_steps=len(actions) + 1) as rollout:
            rollout.reset(seed=seed)
            for a in noisy:
                _, info = rollout.step(a)
        spilled.append(info.spill_count)
    return dict(perturbation=1e-6, runs=runs, runs_with_spill=int(sum(n > 0 for n in spilled)), spilled=spilled)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--perturbations", type=int, default=16, help="reruns of each seed that spilled")
    args = parser.parse_args()
    actions, *_ = scripted_stir_fry(n_cycles=4)
    per_content, pos_err, rot_err, sensitivity = {}, [], [], {}
    for kind in tqdm(sorted(CONTENT_TYPES), desc="contents"):
        maxima, spills = [], []
        for seed in range(args.seeds):
            with TaskRollout(content=kind, camera_hz=None, max_episode_steps=len(actions) + 1) as rollout:
                rollout.reset(seed=seed)
                achieved = []
                for a in actions:
                    obs, info = rollout.step(a)
                    achieved.append(obs.tool_poses)
                maxima.append(np.array(rollout.completed_cycle_maxima(info)[1:]))  # skip the first cycle
            err = np.abs(np.stack(achieved)[1:] - actions[:-1])
            pos_err.append(np.concatenate([err[:, WOK][:, :3], err[:, SPATULA][:, :3]], 1))
            rot_err.append(np.concatenate([err[:, WOK][:, 3:], err[:, SPATULA][:, 3:]], 1))
            spills.append(info.spill_count)
            if info.spill_count:
                sensitivity[f"{kind} seed {seed}"] = perturbed_spills(actions, kind, seed, args.perturbations)
        m = np.concatenate(maxima)
        per_content[kind] = dict(cycle_max_delta_mean=round(float(m.mean()), 3), cycle_max_delta_min=round(float(m.min()), 3),
                                 cycle_max_delta_max=round(float(m.max()), 3), spilled_particles_total=int(sum(spills)))
    means = [v["cycle_max_delta_mean"] for v in per_content.values()]
    pos, rot = np.concatenate(pos_err), np.concatenate(rot_err)
    result = dict(
        motion="scripted_stir_fry(n_cycles=4), cycles 2-4", seeds=args.seeds, per_content=per_content,
        spread_of_means=round(max(means) - min(means), 3),
        tracking=dict(position_mm_rms=round(float(np.sqrt((pos**2).mean()) * 1000), 2),
                      position_mm_max=round(float(pos.max() * 1000), 2),
                      rotation_deg_rms=round(float(np.degrees(np.sqrt((rot**2).mean()))), 2),
                      rotation_deg_max=round(float(np.degrees(rot.max())), 2)),
        spill_sensitivity=sensitivity)
    save_result(RESULTS, result)


if __name__ == "__main__":
    main()
