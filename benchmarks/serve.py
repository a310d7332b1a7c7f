"""WokServe-v1 with the serve demonstrator: what the spatula adds to the pour.

On N contents per seed (`stirfry_eval.cases`: rice / vegetables / sauce in turn, portions of 150-250 rice
grains' volume), two rows in the same run:
  demonstrator  the serve demonstrator's commanded motion (stirfry_datasets.serve_demonstrator), wok and spatula
  wok_alone     the same wok motion, the spatula parked beside it (motions.park_spatula): the residue the
                spatula removes
  wok_alone_shaken  the wok alone, shaken 2 cm forward and back at 2.5 Hz while held tilted (ServeShape.shake):
                whether a cook's shake does the spatula's job
Per episode: the shares of particles on the plate (at rest), left in the wok (residue) and spilled, success
(WokServe-v1's rule at the last step), peak spatula-wok force and contact share. Rates with 95 % Wilson
intervals.  Usage: python benchmarks/serve.py [--contents 20 --seeds 0 1 2 --workers 2]
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).parent))
from bench_common import save_result  # noqa: E402

METHODS = ("demonstrator", "wok_alone", "wok_alone_shaken")
SHAKE = 0.02  # [m] the wok_alone_shaken row's ServeShape.shake
OUT = Path(__file__).parent / "results" / "serve_demonstrator.json"


def run(job) -> dict:
    from stirfry_datasets.serve_demonstrator import sample_serve_demo
    from stirfry_tasks.motions import park_spatula
    from stirfry_tasks.rollout import TaskRollout
    from stirfry_tasks.spec import CONTROL_FREQ, SPATULA

    method, case = job
    actions = sample_serve_demo(case.seed, shake=SHAKE if method == "wok_alone_shaken" else 0.0).actions
    if method != "demonstrator":
        actions[:, SPATULA] = park_spatula(len(actions), 1 / CONTROL_FREQ)
    force = []
    with TaskRollout(task="WokServe-v1", content=case.material, num_particles=case.particles, camera_hz=None,
                     max_episode_steps=len(actions) + 1) as rollout:
        rollout.reset(seed=case.seed)
        for a in actions:
            _, info = rollout.step(a)
            force.append(info.spatula_wok_force)
    force = np.array(force)
    return dict(method=method, content=case.material, particles=case.particles, seed=case.seed, success=info.success,
                plate_share_at_rest=round(info.plate_share_at_rest, 4), plate_share=round(info.plate_share, 4),
                residue_share=round(info.residue_share, 4), spilled_share=round(info.spilled_share, 4),
                peak_spatula_wok_force_N=round(float(force.max()), 2),
                spatula_contact_share=round(float(np.mean(force > 0)), 4))


def summarise(rows: list[dict]) -> dict:
    from scipy.stats import binomtest

    wins = sum(r["success"] for r in rows)
    ci = binomtest(wins, len(rows)).proportion_ci(0.95, method="wilson")
    mean = lambda k: round(float(np.mean([r[k] for r in rows])), 4)  # noqa: E731
    return dict(episodes=len(rows), success_pc=round(100 * wins / len(rows), 1),
                success_pc_ci95=[round(100 * ci.low, 1), round(100 * ci.high, 1)],
                plate_share_at_rest=mean("plate_share_at_rest"), residue_share=mean("residue_share"),
                max_residue_share=max(r["residue_share"] for r in rows), spilled_share=mean("spilled_share"),
                episodes_over_spill_limit=sum(r["spilled_share"] > 0.02 for r in rows),
                peak_spatula_wok_force_N=max(r["peak_spatula_wok_force_N"] for r in rows),
                mean_episode_peak_spatula_wok_force_N=mean("peak_spatula_wok_force_N"),
                spatula_contact_share=mean("spatula_contact_share"),
                residue_share_by_content={k: round(float(np.mean([r["residue_share"] for r in rows if r["content"] == k])), 4)
                                          for k in ("rice", "vegetables", "sauce") if any(r["content"] == k for r in rows)})


def main(argv=None) -> int:
    from stirfry_eval.cases import sample_cases
    from stirfry_tasks.rollout import one_torch_thread

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--contents", type=int, default=20)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--portion", type=int, nargs=2, default=(150, 250))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    jobs = [(m, c) for s in args.seeds for c in sample_cases(args.contents, s, tuple(args.portion)) for m in METHODS]
    with ProcessPoolExecutor(args.workers, mp_context=get_context("forkserver"), initializer=one_torch_thread) as pool:
        rows = list(tqdm(pool.map(run, jobs), total=len(jobs), desc="episodes", unit="ep"))
    per_seed = {str(s): {m: summarise([r for r in rows if r["method"] == m and r["seed"] // 1000 == s]) for m in METHODS}
                for s in args.seeds}
    save_result(args.out, dict(command="python benchmarks/serve.py " + " ".join(argv if argv is not None else sys.argv[1:]),
                               contents=args.contents, seeds=args.seeds, portion=list(args.portion),
                               methods={m: summarise([r for r in rows if r["method"] == m]) for m in METHODS},
                               per_seed=per_seed, episodes=rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
