"""How the per-cycle maximum displacement responds to the leader's knobs: the closed loop's prior.

The scripted a/b/c/d motion with the push amplitude (and, separately, the tilt) varied, for every content
type; per-cycle maxima from the simulator's delta and from the top camera (vision pipeline, 10 Hz), scored
over the windows the closed loop uses (`feedback.cycle_windows`). Reports d(delta)/d(push) and
d(delta)/d(tilt) per content type as least-squares slopes, and where the content's peak falls in the cycle.
Writes benchmarks/results/push_sensitivity.json.   Usage: python benchmarks/push_sensitivity.py [--seed 0]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bench_common import camera_run, save_result
from stirfry_policy.feedback import cycle_maxima
from stirfry_tasks.content import CONTENT_TYPES
from stirfry_tasks.motions import CycleShape, scripted_stir_fry

RESULTS = Path(__file__).parent / "results" / "push_sensitivity.json"
PUSHES = (0.07, 0.09, 0.11, 0.13, 0.15)
TILTS = (0.25, 0.40, 0.55)


def run(kind: str, shape: CycleShape, seed: int) -> dict:
    actions, _, cycle = scripted_stir_fry(n_cycles=4, shape=shape)
    r = camera_run(actions, kind, seed)
    sim, cam, spill = r["after"], r["camera"], r["spill"]
    starts = [int(np.argmax(cycle == k)) for k in range(1, 5)]
    peak = [int(np.argmax(sim[s:s + 70])) / np.diff(starts).mean() for s in starts[1:]]  # into the next cycle
    return dict(sim=float(np.mean(list(cycle_maxima(sim, cycle).values()))),
                camera=float(np.mean(list(cycle_maxima(cam, cycle).values()))), spill=spill, peak=float(np.mean(peak)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out = {}
    for kind in tqdm(sorted(CONTENT_TYPES), desc="contents"):
        by_push = [run(kind, CycleShape(push=p), args.seed) for p in PUSHES]
        by_tilt = [run(kind, CycleShape(tilt=a), args.seed) for a in TILTS]
        slope = lambda x, rows, key: float(np.polyfit(x, [r[key] for r in rows], 1)[0])  # noqa: E731
        out[kind] = dict(
            push_m=list(PUSHES), sim_by_push=[round(r["sim"], 3) for r in by_push],
            camera_by_push=[round(r["camera"], 3) for r in by_push], spill_by_push=[r["spill"] for r in by_push],
            tilt_rad=list(TILTS), sim_by_tilt=[round(r["sim"], 3) for r in by_tilt],
            d_delta_d_push_sim=round(slope(PUSHES, by_push, "sim"), 2),
            d_delta_d_push_camera=round(slope(PUSHES, by_push, "camera"), 2),
            d_delta_d_tilt_sim=round(slope(TILTS, by_tilt, "sim"), 3),
            peak_into_next_cycle=round(float(np.mean([r["peak"] for r in by_push])), 2))
    save_result(RESULTS, dict(motion="scripted_stir_fry(n_cycles=4), push/tilt varied", seed=args.seed, per_content=out))


if __name__ == "__main__":
    main()
