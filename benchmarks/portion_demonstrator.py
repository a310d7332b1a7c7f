"""The StirFry demonstrator across portions: does it keep the content in the wok from half to twice the usual
portion, and what its portion rule (`demonstrator.portion_push`, `portion_tilt`) does against the usual strokes.

Per demo seed, material and portion (rice grains' volume), the demonstrator's 4-cycle demonstration (the wok and
the spatula, as `stirfry-data generate --portion` writes it, at scale 1) is executed in StirFry-v1 without the
camera, env seed = demo seed x 1000, the material's properties drawn from it. Methods:
  portion_rule   the demonstrator as it is: the push `portion_push(portion / usual)` and the tilt
                 `portion_tilt(portion / usual)` of its usual ones
  push_only      ablation: the same cook lowering only the push (its usual tilt at every portion)
  usual_strokes  ablation: the same cook ignoring the portion (the usual push and tilt at every portion)
The ablations run only where they differ from the rule (portions over the usual one).
Reported per method and portion: spill episodes (95 % Wilson interval) and particles, the content's reach toward
the back and the front rim (the simulator's, over the rim radius: the largest of any episode, and the mean of the
episodes' largest), and the mean of the episodes' largest displacement delta.

Writes benchmarks/results/portion_demonstrator.json.   Usage: python benchmarks/portion_demonstrator.py [--seeds 4]
"""

from __future__ import annotations

import argparse
import itertools
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from bench_common import save_result
from tqdm import tqdm

RESULTS = Path(__file__).parent / "results" / "portion_demonstrator.json"
MATERIALS = ("rice", "vegetables", "sauce")
ABLATIONS = ("push_only", "usual_strokes")


def episode(job: tuple) -> dict:
    """One demonstration executed: its spill, reaches and largest delta."""
    method, seed, material, grains = job
    from stirfry_datasets import demonstrator
    from stirfry_tasks.portions import USUAL_PORTION, portion_particles
    from stirfry_tasks.rollout import run_actions

    fill = 1.0 if method == "usual_strokes" else grains / USUAL_PORTION
    tilt_rule = method == "portion_rule"
    demo = demonstrator.sample_demo(seed, n_cycles=4, fill=fill, tilt_rule=tilt_rule)
    run = run_actions(demo.actions, seed=seed * 1000, content=material, num_particles=portion_particles(material, grains))
    back, front, delta = (run.series(k) for k in ("content_reach_back", "content_reach_front", "displacement"))
    return dict(method=method, seed=seed, material=material, grains=grains, push_share=demonstrator.portion_push(fill),
                tilt_share=demonstrator.portion_tilt(fill) if tilt_rule else 1.0,
                spilled_particles=run.infos[-1].spill_count, max_reach_back=round(float(max(back)), 3),
                max_reach_front=round(float(max(front)), 3), max_displacement=round(float(max(delta)), 4))


def summary(rows: list[dict]) -> dict:
    from scipy.stats import binomtest

    spills = sum(r["spilled_particles"] > 0 for r in rows)
    interval = binomtest(spills, len(rows)).proportion_ci(0.95, method="wilson")
    return dict(episodes=len(rows), spill_episodes=spills,
                spill_episodes_pc_ci95=[round(100 * interval.low, 1), round(100 * interval.high, 1)],
                spilled_particles=sum(r["spilled_particles"] for r in rows),
                spill_by_material={m: sum(r["spilled_particles"] > 0 for r in rows if r["material"] == m) for m in MATERIALS},
                max_reach_back=max(r["max_reach_back"] for r in rows), max_reach_front=max(r["max_reach_front"] for r in rows),
                mean_peak_reach_back=round(float(np.mean([r["max_reach_back"] for r in rows])), 3),
                mean_peak_reach_front=round(float(np.mean([r["max_reach_front"] for r in rows])), 3),
                mean_max_displacement=round(float(np.mean([r["max_displacement"] for r in rows])), 4),
                push_share=rows[0]["push_share"], tilt_share=rows[0]["tilt_share"])


def main() -> int:
    from stirfry_tasks.portions import USUAL_PORTION

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4, help="demo seeds 0..N-1")
    parser.add_argument("--portions", type=float, nargs="+", default=[100, 200, 300, 400])
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    jobs = [("portion_rule", *job) for job in itertools.product(range(args.seeds), MATERIALS, args.portions)]
    jobs += [(method, *job) for method in ABLATIONS for job in itertools.product(range(args.seeds), MATERIALS, args.portions)
             if job[2] > USUAL_PORTION]
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(tqdm(pool.map(episode, jobs), total=len(jobs), desc="episodes"))
    methods = {}
    for method in ("portion_rule", *ABLATIONS):
        mine = [r for r in rows if r["method"] == method]
        methods[method] = {f"{g:g}": summary([r for r in mine if r["grains"] == g])
                           for g in args.portions if any(r["grains"] == g for r in mine)}
    save_result(RESULTS, dict(seeds=args.seeds, cycles=4, usual_portion=USUAL_PORTION, materials=list(MATERIALS),
                              methods=methods, episodes=rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
