"""Scores of `stirfry-eval`: per episode (success, rounds to success, final error, spill, force, coordination,
camera error) and per method (rates with 95 % Wilson intervals and means).

An episode succeeds when its last two completed cycles each peak within the env's tolerance of the
demonstrations' displacement (the policy's learned target, simulator measure) and nothing spilled; rounds
to success counts the closed loop's push changes before the first step the env reports success.
Coordination: nDTW (stirfry_policy.metrics) of the commanded vs the achieved spatula poses, with the train
split's range. Spatula contact: the share of control steps with a spatula-wok force, overall and per phase
of the executed wok motion (`motions.phases_of_wok_motion`, so every method is split alike). Spill sides: the
spilled particles by the quarter of the rim they left by (front = the push direction, spatula side = -y). Unreached steps: control steps whose commanded pose an arm could not reach (the IK failed, or
the action was clipped to the action space).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stirfry_tasks.motions import PHASES, phases_of_wok_motion
from stirfry_tasks.spec import ACTION, CONTROL_FREQ, QUALITY_KEYS, SPATULA

from .cases import MATERIALS
from .running import EpisodeRun


def spatula_range(dataset: Path) -> tuple[np.ndarray, np.ndarray]:
    """The train split's spatula pose range, as nDTW defines it."""
    from stirfry_datasets.record import read_episodes, read_splits

    train = read_splits(dataset)["splits"]["train"]
    poses = np.concatenate([cols[ACTION][:, SPATULA] for e, cols in read_episodes(dataset, (ACTION,)).items() if e in train])
    return poses.min(0).astype(np.float64), poses.max(0).astype(np.float64)


def score(ep: EpisodeRun, target: float, pose_range) -> dict:
    from stirfry_policy.metrics import ndtw

    s = ep.series
    success_steps = np.flatnonzero(s["success"])
    success = bool(s["success"][-1])
    rounds = None
    if len(success_steps):
        first = success_steps[0]
        rounds = sum(1 for r in ep.rounds if r.changed and r.step < first)
    last = np.asarray(ep.cycle_maxima[-2:])
    commanded, achieved = np.stack(s["commanded_spatula"])[:-1], np.stack(s["achieved_spatula"])[1:]
    vision, privileged = np.asarray(s["vision"]), np.asarray(s["frame_displacement"])
    seen = np.isfinite(vision)
    spilled = np.flatnonzero(np.asarray(s["spill"]) > 0)
    return dict(
        content=ep.case.material, particles=ep.case.particles, seed=ep.case.seed, portion_grains=ep.case.grains,
        success=success, rounds_to_success=rounds, success_within_3_rounds=success and rounds is not None and rounds <= 3,
        final_abs_error=round(float(np.abs(last - target).mean()), 4) if len(last) else None,
        cycle_maxima=[round(x, 3) for x in ep.cycle_maxima], spilled_particles=int(ep.spill),
        first_spill_cycle=int(s["cycle"][spilled[0]]) if len(spilled) else None,
        spilled_by_side=spill_sides(ep.spill_exits),
        peak_spatula_wok_force_N=round(float(max(s["force"])), 2),
        spatula_contact_share=round(float(np.mean(np.asarray(s["force"]) > 0)), 4),
        **contact_by_phase(np.asarray(s["force"]) > 0, s.get("achieved_wok")),
        **ep.quality,
        coordination_ndtw=round(ndtw(commanded, achieved, *pose_range), 5),
        vision_mae=round(float(np.abs(vision[seen] - privileged[seen]).mean()), 4) if seen.any() else None,
        unreached_steps=int(np.sum(s["unreached"])),
        **blade_band_clips(s.get("blade_band_move")),
        feedback_rounds=[dict(cycle=r.cycle, measured=r.measured, push=r.push, changed=r.changed) for r in ep.rounds])


BAND_CLIP_M = 1e-6  # a move of the blade band under a micrometre is rounding, not a clip


def blade_band_clips(moves: list[float] | None) -> dict:
    """How often, and by how much, the blade band moved the follower's commanded blade in an episode: the share of
    steps it clipped, the share it raised the blade (the follower's blade under the band), and the mean and largest
    move of the clipped steps [mm]. Empty for a method without the band."""
    if moves is None:
        return {}
    moves = np.asarray(moves)
    size = np.abs(moves)
    clipped = size > BAND_CLIP_M
    return dict(blade_band_clip_share=round(float(clipped.mean()), 4),
                blade_band_raise_share=round(float((moves > BAND_CLIP_M).mean()), 4),
                blade_band_clip_mean_mm=round(1000 * float(size[clipped].mean()), 2) if clipped.any() else 0.0,
                blade_band_clip_max_mm=round(1000 * float(size.max()), 2))


def blade_band_summary(rows: list[dict], mean) -> dict:
    """`blade_band_clips` over a method's episodes that have it: the means of the shares and of the mean move, and
    the largest move of any (empty where none has it)."""
    banded = [r for r in rows if "blade_band_clip_share" in r]
    if not banded:
        return {}
    return ({k: mean(k) for k in ("blade_band_clip_share", "blade_band_raise_share", "blade_band_clip_mean_mm")}
            | {"blade_band_clip_max_mm": max(r["blade_band_clip_max_mm"] for r in banded)})


SPILL_SIDES = ("front", "spatula_side", "back", "far_side")  # wok frame: +x (the push), -y (the spatula arm), -x, +y


def spill_sides(exits: np.ndarray) -> dict[str, int]:
    """Spilled particles counted by the quarter of the rim they left by (wok frame, seen from above)."""
    angle = np.degrees(np.arctan2(exits[:, 1], exits[:, 0])) if len(exits) else np.zeros(0)
    quarter = np.round(angle / 90).astype(int) % 4  # 0: front (+x), 1: +y, 2: back, 3: -y
    names = {0: "front", 1: "far_side", 2: "back", 3: "spatula_side"}
    return {side: int(sum(names[q] == side for q in quarter)) for side in SPILL_SIDES}


PHASE_CONTACT_KEYS = tuple(f"spatula_contact_share_{p}" for p in PHASES)


def contact_by_phase(contact: np.ndarray, wok: list | None) -> dict:
    """The share of each phase's control steps with spatula-wok contact (None for a phase the wok never ran)."""
    if not wok:
        return {}
    phase = phases_of_wok_motion(np.stack(wok), 1 / CONTROL_FREQ)
    return {key: round(float(contact[phase == i].mean()), 4) if (phase == i).any() else None
            for i, key in enumerate(PHASE_CONTACT_KEYS)}


PORTION_BINS = ((0.0, 0.75), (0.75, 1.25), (1.25, 1.6), (1.6, float("inf")))  # the portion over the usual one


def portion_bin(grains: float) -> str:
    """The bin ('0.75-1.25x', ...) of a portion of `grains` rice grains' volume, against the usual portion."""
    from stirfry_tasks.portions import USUAL_PORTION

    fill = grains / USUAL_PORTION
    low, high = next(b for b in PORTION_BINS if b[0] <= fill < b[1])
    return f"<{high:g}x" if low == 0 else f">={low:g}x" if high == float("inf") else f"{low:g}-{high:g}x"


def rates(rows: list[dict]) -> dict:
    """Success and spill episodes of `rows`, each with its 95 % Wilson interval."""
    from scipy.stats import binomtest

    out = dict(episodes=len(rows))
    for name, hits in (("success", sum(r["success"] for r in rows)),
                       ("spill_episodes", sum(r["spilled_particles"] > 0 for r in rows))):
        ci = binomtest(hits, len(rows)).proportion_ci(0.95, method="wilson")
        out |= {f"{name}_pc": round(100 * hits / len(rows), 1), f"{name}_pc_ci95": [round(100 * ci.low, 1), round(100 * ci.high, 1)]}
    return out


def by_portion(rows: list[dict]) -> dict:
    """`rates` per portion bin (PORTION_BINS, in order) and per material: what `--portion` spreads."""
    drawn = [r for r in rows if r.get("portion_grains") is not None]
    bins = {}
    for r in sorted(drawn, key=lambda r: r["portion_grains"]):
        bins.setdefault(portion_bin(r["portion_grains"]), []).append(r)
    return dict(by_portion_bin={k: rates(v) for k, v in bins.items()},
                by_content={k: rates([r for r in rows if r["content"] == k]) for k in MATERIALS
                            if any(r["content"] == k for r in rows)})


def summarise(rows: list[dict]) -> dict:
    def mean(key):
        vals = [r[key] for r in rows if r.get(key) is not None]
        return round(float(np.mean(vals)), 4) if vals else None

    rounds = [r["rounds_to_success"] for r in rows if r["success"] and r["rounds_to_success"] is not None]
    overall = rates(rows)
    return dict(**{k: overall[k] for k in ("episodes", "success_pc", "success_pc_ci95")},
                success_within_3_rounds_pc=round(100 * np.mean([r["success_within_3_rounds"] for r in rows]), 1),
                mean_rounds_to_success=round(float(np.mean(rounds)), 2) if rounds else None,
                final_abs_error=mean("final_abs_error"), spill_episodes=sum(r["spilled_particles"] > 0 for r in rows),
                spilled_particles=sum(r["spilled_particles"] for r in rows),
                spilled_by_side={k: sum(r["spilled_by_side"][k] for r in rows if "spilled_by_side" in r) for k in SPILL_SIDES},
                mean_episode_peak_spatula_wok_force_N=mean("peak_spatula_wok_force_N"),
                coordination_ndtw=mean("coordination_ndtw"),
                peak_spatula_wok_force_N=max((r["peak_spatula_wok_force_N"] for r in rows), default=None),
                spatula_contact_share=mean("spatula_contact_share"),
                **{k: mean(k) for k in PHASE_CONTACT_KEYS if any(k in r for r in rows)},
                **{k: mean(k) for k in QUALITY_KEYS if all(k in r for r in rows)},
                vision_mae=mean("vision_mae"), unreached_steps=sum(r.get("unreached_steps", 0) for r in rows),
                **blade_band_summary(rows, mean),
                success_pc_by_content={k: round(100 * np.mean([r["success"] for r in rows if r["content"] == k]), 1)
                                       for k in MATERIALS if any(r["content"] == k for r in rows)},
                **by_portion(rows))
