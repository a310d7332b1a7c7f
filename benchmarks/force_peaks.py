"""Where a closed-loop episode's peak spatula-wok force comes from: the episodes of a `stirfry-eval` results file
that peaked highest, run again step by step.

For the `--episodes` highest-peaking episodes of `--method` in `--results` (their contents drawn again from the
file's seed and portion range, as `stirfry-eval` drew them), each of `--methods` runs the same content. Per
control step it records the force (`StepInfo.spatula_wok_force`, the last physics step's), the leader's planned
phase and its progress, the follower's window slides (`inference.IncrementalFollower` re-primes on the last
`window_keep` steps when its window is full), the blade's height above where it first meets the bowl
(`agents.blade_height_above_bowl`) as commanded (under the achieved wok, and under the wok the leader planned for
the step) and as achieved, the wok's speed, and how far the blade band moved the follower's blade.

Every step whose force passes `--over` is an event. An event reports its phase and progress, how many steps after
the follower's last window slide it came, the forces around it, the achieved blade's approach speed toward the
bowl over the step before it, the commanded height change over that step, the band's shift, and the height series
of the steps before it. Per method: the events, how many came within one step of a slide, and the share of all
steps that lie within one step of a slide (what chance alone would give). Each episode's peak in the results
file is reported beside its rerun (a checkpoint retrained from the same recipe may differ a little).

`--set FIELD=VALUE` changes a config field for every method, e.g. `--set window_keep=32` (the follower's window
keeps half its 64 steps when it slides, instead of 48) or `--set blade_band_smooth=0` (the band constant over
each bin of phase progress): the ablations.

Writes benchmarks/results/force_peaks.json (or --out).
Usage: python benchmarks/force_peaks.py --policy CKPT --dataset DIR --results benchmarks/results/closed_loop_portions_seed4.json
       [--method closed_loop --episodes 2 --methods closed_loop,closed_loop_no_band,open_loop --over 15]
       [--set window_keep=32 --set blade_band_smooth=0 --out benchmarks/results/force_peaks_before.json]
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np
from bench_common import save_result

from stirfry_eval.cases import sample_cases
from stirfry_eval.cli import parse_overrides
from stirfry_eval.methods import METHODS, load_policy
from stirfry_eval.running import EPISODE_TORCH_THREADS, RunSettings, run_episode
from stirfry_tasks.agents import blade_height_above_bowl
from stirfry_tasks.spec import CONTROL_FREQ, IMAGE

RESULTS = Path(__file__).parent / "results" / "force_peaks.json"
AROUND = 2  # steps either side of an event in its force window
WINDOW = 4  # steps before an event (and one after) in its height series


def run(method: str, case, settings: RunSettings) -> tuple[dict[str, np.ndarray], dict]:
    """One episode of `method` as stirfry-eval runs it (`running.run_episode`), with what the blade band and the
    follower's window did at each step -> (per-step series, the follower's window and band settings, the same for every method of a run)."""
    how = METHODS[method]
    policy = load_policy(settings.policy, how.feedback, settings.overrides + how.overrides)[0]  # the episode's own
    shifts, phases, planned, starts = [], [], [], []
    band = policy.commanded_spatula

    def recorded(wok, spatula, t):  # the follower's blade before and after the band, under the planned wok
        out = band(wok, spatula, t)
        shifts.append(float((out - spatula)[0, 2]))
        phases.append(policy.closed_loops[0].phase_at(t))
        planned.append(wok[0].cpu().numpy().astype(np.float64))
        starts.append(policy._follower.start)  # the follower's window start: it moves when the window slides
        return out

    policy.commanded_spatula = recorded
    try:
        episode = run_episode(method, case, settings, record=False)
    finally:
        del policy.commanded_spatula  # the cached policy is shared by later runs
    follower = dict(context=policy.config.context, window_keep=policy._follower.keep,
                    blade_band_smooth=bool(policy.config.blade_band_smooth),
                    blade_band_lowers=bool(policy.config.blade_band_lowers))
    series = episode.series
    s = dict(force=np.asarray(series["force"], np.float64), commanded=np.asarray(series["commanded_spatula"]),
             achieved=np.asarray(series["achieved_spatula"]), wok=np.asarray(series["achieved_wok"]))
    s["height_commanded"] = np.array([blade_height_above_bowl(w, c) for w, c in zip(s["wok"], s["commanded"])])
    # the same command against the wok the leader planned (what the follower placed the blade under)
    s["height_commanded_planned_wok"] = np.array([blade_height_above_bowl(w, c) for w, c in zip(planned, s["commanded"])])
    s["height_achieved"] = np.array([blade_height_above_bowl(w, a) for w, a in zip(s["wok"], s["achieved"])])
    s["band_shift"] = np.asarray(shifts)
    s["window_slide"] = np.diff(np.asarray(starts), prepend=0) != 0  # the follower re-primed its window at this step
    s["phase"] = np.array([p for p, _ in phases])
    s["progress"] = np.array([q for _, q in phases])
    s["wok_speed"] = np.linalg.norm(np.gradient(s["wok"][:, :3], axis=0), axis=1) * CONTROL_FREQ
    return s, follower


def steps_since_slide(slide: np.ndarray, t: int) -> int | None:
    """Steps from the follower's last window slide at or before step t to t (None: no slide yet)."""
    slides = np.nonzero(slide[:t + 1])[0]
    return int(t - slides[-1]) if len(slides) else None


def events(s: dict[str, np.ndarray], over: float) -> list[dict]:
    out = []
    for t in np.nonzero(s["force"] > over)[0]:
        before = max(t - 1, 0)
        out.append(dict(
            step=int(t), phase=int(s["phase"][t]), progress=round(float(s["progress"][t]), 3),
            window_slide_steps_before=steps_since_slide(s["window_slide"], t),
            force_N=[round(float(f), 2) for f in s["force"][max(t - AROUND, 0):t + AROUND + 1]],
            approach_speed_m_s=round(float(s["height_achieved"][before] - s["height_achieved"][t]) * CONTROL_FREQ, 4),
            commanded_height_change_mm=round(float(s["height_commanded"][t] - s["height_commanded"][before]) * 1e3, 2),
            achieved_height_before_mm=round(float(s["height_achieved"][before]) * 1e3, 2),
            band_shift_at_event_mm=round(float(s["band_shift"][t]) * 1e3, 2),
            wok_speed_m_s=round(float(s["wok_speed"][t]), 3),
            **{f"{k}_mm": [round(float(h) * 1e3, 2) for h in s[k][max(t - WINDOW, 0):t + 2]]
               for k in ("height_commanded", "height_commanded_planned_wok", "height_achieved", "band_shift")}))
    return out


def near_slide(slide: np.ndarray) -> np.ndarray:
    """(T,) the steps at a window slide or one step after it."""
    return slide | np.concatenate([[False], slide[:-1]])


def summary(runs: list[dict]) -> dict:
    found = [e for r in runs for e in r["events"]]
    return dict(events=len(found), events_within_1_step_of_a_slide=sum(
        e["window_slide_steps_before"] is not None and e["window_slide_steps_before"] <= 1 for e in found),
        steps_within_1_step_of_a_slide_share=round(float(np.mean([r["near_slide_step_share"] for r in runs])), 4),
        highest_peak_N=max(r["peak_N"] for r in runs))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--policy", required=True)
    p.add_argument("--dataset", required=True)
    p.add_argument("--results", type=Path, required=True, help="a stirfry-eval results file (StirFry-v1)")
    p.add_argument("--method", default="closed_loop", help="whose highest-peaking episodes to run again")
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--methods", default="closed_loop,closed_loop_no_band,open_loop")
    p.add_argument("--over", type=float, default=15.0, help="[N] a step over it is an event")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="a structured_transformer config field for every method (an ablation: give it its own --out)")
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args()
    overrides = parse_overrides(p, args.overrides)
    table = json.loads(args.results.read_text())
    methods = args.methods.split(",")
    if args.method not in table["episodes"] or methods[0] != args.method:
        raise SystemExit(f"--method {args.method!r} must be in {args.results} ({', '.join(table['episodes'])}) and "
                         f"first in --methods")
    cases = sample_cases(table["contents"], table["seed"], tuple(table["portion"]))
    rows = sorted(enumerate(table["episodes"][args.method]), key=lambda r: -r[1]["peak_spatula_wok_force_N"])
    result = dict(command=shlex.join(["python", "benchmarks/force_peaks.py", *sys.argv[1:]]), source=str(args.results),
                  seed=table["seed"], portion=table["portion"], over_N=args.over, overrides=dict(overrides),
                  episode_torch_threads=EPISODE_TORCH_THREADS, episodes=[])
    image_size = load_policy(args.policy, None)[0].config.input_features[IMAGE].shape[-1]
    settings = RunSettings(policy=args.policy, act=None, dataset=args.dataset, length=table["episode_length"],
                           target=table["target_displacement"], image_size=image_size, overrides=overrides)
    for index, recorded in rows[:args.episodes]:
        case = cases[index]
        entry = dict(index=index, content=case.material, portion_grains=case.grains,
                     peak_in_results_N=recorded["peak_spatula_wok_force_N"], methods={})
        for method in methods:
            s, result["follower"] = run(method, case, settings)
            entry["methods"][method] = dict(peak_N=round(float(s["force"].max()), 2),
                                            peak_step=int(s["force"].argmax()), events=events(s, args.over))
            entry["methods"][method]["near_slide_step_share"] = round(float(near_slide(s["window_slide"]).mean()), 4)
            print(method, case, entry["methods"][method]["peak_N"], flush=True)
        result["episodes"].append(entry)
    result["by_method"] = {m: summary([e["methods"][m] for e in result["episodes"]]) for m in methods}
    save_result(args.out, result)


if __name__ == "__main__":
    main()
