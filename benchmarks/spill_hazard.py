"""How often content spills, against how far it moves: the hazard behind the closed loop's spills.

The scripted a/b/c/d motion for 12 cycles (an evaluation episode's length) on the same N randomised contents
as `stirfry-eval` draws them (type in turn, portion 150-250 grains' volume, properties from the env seed),
for several push amplitudes and pull-back durations, with the spatula at the scripted height and raised
(`lift`, world z: the policy's `spatula_clearance`): all the time, for the push only (raised over the pull
back before it, lowered over the tilt after it), or for the pull back only (raised over the tilt before it,
lowered over the first half of the push after it). The pull back drives the displacement: the wok brakes at
its end and throws the content against the back wall, where a particle sometimes climbs over the rim. A
slower pull back brakes more gently, so it is run with a longer push too, to compare at equal displacement.
Reports per variant the mean per-cycle maximum delta (simulator, cycles 3-12), the episodes that spilled
(with a Wilson 95 % interval) and the spilled particles, the commanded peak braking of the pull back, and
whether the content's reach (the outermost particle's radial distance over the rim radius, simulator) warns of
a spill: its maximum before the first spill in the episodes that spilled, against the others' maximum.
Writes benchmarks/results/spill_hazard.json.   Usage: python benchmarks/spill_hazard.py [--contents 20 --workers 2]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bench_common import save_result

from stirfry_tasks.spec import CONTROL_FREQ

RESULTS = Path(__file__).parent / "results" / "spill_hazard.json"
SEED = 7  # not stirfry-eval's seed 0: these contents are not the ones its table reports
CYCLES = 12
# (push [m], pull-back duration [s], spatula lift [m], when it is lifted); the scripted default is (0.11, 0.30, 0)
VARIANTS = ((0.10, 0.30, 0.0, "always"), (0.12, 0.30, 0.0, "always"), (0.14, 0.30, 0.0, "always"),
            (0.14, 0.45, 0.0, "always"), (0.18, 0.45, 0.0, "always"),
            (0.12, 0.30, 0.02, "always"), (0.14, 0.30, 0.02, "always"), (0.14, 0.30, 0.04, "always"),
            (0.12, 0.30, 0.02, "push"), (0.14, 0.30, 0.02, "push"), (0.14, 0.30, 0.03, "pull_back"))
REACH_WARNING = 0.97  # outermost particle / rim radius: where the camera's analysed interior ends


def shape(push: float, pull_back: float):
    from stirfry_tasks.motions import CycleShape

    default = CycleShape()
    return CycleShape(push=push, durations=(*default.durations[:2], pull_back))


def lift_profile(phase: np.ndarray, when: str) -> np.ndarray:
    """(T,) fraction of the lift per step, along minimum-jerk ramps: 1 throughout ("always"); for the push only
    ("push": up over each pull back, held through the next push, down over its tilt); or for the pull back only
    ("pull_back": up over each tilt, held through the pull back, down over the first half of the next push)."""
    from stirfry_tasks.motions import min_jerk

    if when == "always":
        return np.ones(len(phase))
    lift = np.zeros(len(phase))
    edges = np.flatnonzero(np.diff(phase) != 0) + 1
    rises, holds = (3, 1) if when == "push" else (2, 3)  # phases b = 1, c = 2, d = 3
    for s, e in zip(np.r_[0, edges], np.r_[edges, len(phase)]):
        ramp = min_jerk(np.arange(1, e - s + 1) / (e - s))
        before = lift[s - 1] if s > 0 else 0.0  # the first push, from rest, follows no lift
        if phase[s] == rises:
            lift[s:e] = ramp
        elif phase[s] == holds:
            lift[s:e] = before
        elif when == "push" and phase[s] == 2:
            lift[s:e] = before * (1 - ramp)
        elif when == "pull_back" and phase[s] == 1:
            half = (e - s) // 2
            lift[s:s + half] = before * (1 - min_jerk(np.arange(1, half + 1) / half))
    return lift


def episode(job) -> dict:
    (push, pull_back, lift, when), content = job
    from stirfry_tasks.motions import scripted_stir_fry
    from stirfry_tasks.rollout import run_actions
    from stirfry_tasks.spec import SPATULA

    actions, phase, _ = scripted_stir_fry(n_cycles=CYCLES, shape=shape(push, pull_back))
    actions[:, SPATULA][:, 2] += lift * lift_profile(phase, when)  # the spatula's world z
    r = run_actions(actions, seed=content.seed, content=content.material, num_particles=content.particles)
    cycle, spill, reach = r.series("cycle"), r.series("spill_count"), r.series("content_reach")
    # the outermost particle's reach before anything spilled: over cycles 2.. up to the one before the first spill
    last = int(cycle[np.argmax(spill > 0)]) - 1 if spill[-1] > 0 else CYCLES
    before = (cycle >= 2) & (cycle <= last)
    return dict(variant=(push, pull_back, lift, when), kind=content.material, spilled=int(spill[-1]),
                delta=float(np.mean(r.cycle_maxima[2:])),
                reach_before_spill=float(reach[before].max()) if before.any() else None)


def peak_braking(push: float, pull_back: float) -> float:
    """The commanded wok's largest forward acceleration in the pull back (the braking at its end) [m/s^2]."""
    from stirfry_tasks.motions import scripted_stir_fry

    dt = 1.0 / CONTROL_FREQ
    actions, phase, _ = scripted_stir_fry(n_cycles=2, dt=dt, shape=shape(push, pull_back))
    accel = np.gradient(np.gradient(actions[:, 0], dt), dt)
    return float(accel[phase == 3].max())


def reach_summary(rows: list[dict]) -> dict:
    """Whether the outermost particle's reach warns of a spill: its maximum over the cycles before the first
    spill (spilled episodes, where a cycle 2.. precedes it) against its maximum over cycles 2-12 (the
    others), and how the share of each above REACH_WARNING compares."""
    spilled = [r["reach_before_spill"] for r in rows if r["spilled"] > 0 and r["reach_before_spill"] is not None]
    clean = [r["reach_before_spill"] for r in rows if r["spilled"] == 0]
    share = lambda xs: round(float(np.mean(np.array(xs) >= REACH_WARNING)), 2) if xs else None  # noqa: E731
    return dict(reach_before_spill=[round(x, 3) for x in sorted(spilled)],
                reach_no_spill_median=round(float(np.median(clean)), 3) if clean else None,
                reach_no_spill_max=round(float(np.max(clean)), 3) if clean else None,
                share_above_warning_spilled=share(spilled), share_above_warning_no_spill=share(clean))


def main() -> None:
    from scipy.stats import binomtest

    from stirfry_eval.cases import sample_cases
    from stirfry_tasks.rollout import one_torch_thread

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--contents", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    cases = sample_cases(args.contents, SEED, (150, 250))
    jobs = [(v, c) for c in cases for v in VARIANTS]
    with ProcessPoolExecutor(args.workers, mp_context=get_context("forkserver"), initializer=one_torch_thread) as pool:
        rows = list(tqdm(pool.map(episode, jobs), total=len(jobs), desc="episodes", unit="ep"))
    table = []
    for push, pull_back, lift, when in VARIANTS:
        mine = [r for r in rows if r["variant"] == (push, pull_back, lift, when)]
        spilled = sum(r["spilled"] > 0 for r in mine)
        ci = binomtest(spilled, len(mine)).proportion_ci(0.95, method="wilson")
        table.append(dict(push_m=push, pull_back_s=pull_back, spatula_lift_m=lift, lifted=when, peak_braking_m_s2=round(peak_braking(push, pull_back), 1),
                          mean_cycle_max_delta=round(float(np.mean([r["delta"] for r in mine])), 3),
                          spill_episodes=spilled, episodes=len(mine),
                          spill_episodes_pc_ci95=[round(100 * ci.low, 1), round(100 * ci.high, 1)],
                          spilled_particles=int(sum(r["spilled"] for r in mine)),
                          spill_episodes_by_content={k: sum(r["spilled"] > 0 for r in mine if r["kind"] == k)
                                                     for k in sorted({r["kind"] for r in mine})},
                          **reach_summary(mine)))
    save_result(RESULTS, dict(motion=f"scripted_stir_fry(n_cycles={CYCLES}), push, pull-back duration and spatula lift varied",
                              contents=args.contents, seed=SEED, variants=table))


if __name__ == "__main__":
    main()
