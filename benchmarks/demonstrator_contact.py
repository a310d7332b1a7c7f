"""The demonstrations' own spatula-wok contact, by phase: what the closed loop's contact shares compare with.

Per demo seed (`--seed` onwards, the portion recipe's 600-605 by default), the demonstrator's 4-cycle
demonstration at scale 1 (what `stirfry-data generate` records: the wok and the spatula, commanded) is executed
in StirFry-v1 at the usual portion of each material in turn, env seed = demo seed x 1000, without the camera.
Each control step's spatula-wok force is split by the phase of the executed wok motion, read from the motion
itself (`motions.phases_of_wok_motion`), as `stirfry-eval` splits every method's episodes
(`scoring.contact_by_phase`), so the shares compare with its tables' "contact by phase" column.

Reported: per phase, the share of steps in contact (mean over the demos, and the lowest and highest demo), the
overall share, and the peak force.   Writes benchmarks/results/demonstrator_contact.json.
Usage: python benchmarks/demonstrator_contact.py [--demos 6 --seed 600]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from bench_common import save_result
from tqdm import tqdm

from stirfry_eval.cases import MATERIALS
from stirfry_eval.scoring import PHASE_CONTACT_KEYS, contact_by_phase
from stirfry_tasks.motions import PHASES
from stirfry_tasks.spec import WOK

RESULTS = Path(__file__).parent / "results" / "demonstrator_contact.json"


def demonstration_contact(seed: int, material: str) -> dict:
    """One demonstration executed: its contact share by phase, overall, and its peak force."""
    from stirfry_datasets import demonstrator
    from stirfry_tasks.portions import USUAL_PORTION, portion_particles
    from stirfry_tasks.rollout import run_actions

    demo = demonstrator.sample_demo(seed, n_cycles=4)
    run = run_actions(demo.actions, seed=seed * 1000, content=material,
                      num_particles=portion_particles(material, USUAL_PORTION))
    force = run.series("spatula_wok_force")
    wok = [pose[WOK].astype(np.float64) for pose in run.tool_poses]
    return dict(seed=seed, content=material, **contact_by_phase(force > 0, wok),
                spatula_contact_share=round(float(np.mean(force > 0)), 4),
                peak_spatula_wok_force_N=round(float(force.max()), 2))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=int, default=6)
    parser.add_argument("--seed", type=int, default=600, help="the first demo seed")
    args = parser.parse_args()
    rows = [demonstration_contact(args.seed + i, MATERIALS[i % len(MATERIALS)])
            for i in tqdm(range(args.demos), desc="demonstrations")]
    by_phase = {}
    for phase, key in zip(PHASES, PHASE_CONTACT_KEYS):
        shares = [r[key] for r in rows if r.get(key) is not None]
        by_phase[phase] = dict(mean=round(float(np.mean(shares)), 4), lowest=min(shares), highest=max(shares)) \
            if shares else None
    save_result(RESULTS, dict(command=f"python benchmarks/demonstrator_contact.py --demos {args.demos} --seed {args.seed}",
                              demos=args.demos, seed=args.seed, by_phase=by_phase,
                              spatula_contact_share=round(float(np.mean([r["spatula_contact_share"] for r in rows])), 4),
                              peak_spatula_wok_force_N=max(r["peak_spatula_wok_force_N"] for r in rows),
                              episodes=rows))


if __name__ == "__main__":
    main()
