"""How often the closed loop's content enters the spill zone, per `stirfry-eval` results file.

Spills are rare events: one episode more or less in 20 is noise. The share of cycles whose peak displacement
(simulator) exceeds the spill zone, where the scripted motion spills often (benchmarks/spill_hazard.py,
docs/results.md "Spill hazard"), measures the exposure with
every cycle instead of every episode. Reads the files `stirfry-eval` writes (`--results` or `--out`); prints,
per file and method, its success, spill episodes and final error, that share over cycles 2-12, the mean
peak, and per content the mean of the last five peaks, the spill episodes and, for the closed loop, how far
its camera measure of each feedback round lies above the simulator's maxima of the same cycles (the env's
cycles, which the policy's scoring windows trail by a fraction of a cycle). Last, pooled over all files, per
method and content: the spill episodes in each third of the portions (particle counts within the type).

Usage: python benchmarks/closed_loop_excursions.py benchmarks/results/closed_loop*.json [--zone 0.42]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

SPILL_ZONE = 0.42


def camera_minus_simulator(row: dict) -> list[float]:
    """Per feedback round: its measure (camera, the mean over the cycles scored with the current push) minus
    the mean of the simulator's maxima of those cycles (LeaderLoop: a round scoring cycle c that changes the push
    scores from cycle c + 3 on)."""
    out, scored_from, peaks = [], 2, row["cycle_maxima"]  # peaks[k - 1]: cycle k
    for r in row.get("feedback_rounds", []):
        if r["measured"] is not None and r["cycle"] <= len(peaks):
            out.append(r["measured"] - float(np.mean(peaks[scored_from - 1:r["cycle"]])))
        if r["changed"]:
            scored_from = r["cycle"] + 3
    return out


def excursions(rows: list[dict], zone: float) -> dict:
    peaks = [np.asarray(r["cycle_maxima"][1:]) for r in rows]  # cycle 1 starts from rest
    kinds = sorted({r["content"] for r in rows})
    return dict(
        cycles_in_spill_zone_pc=round(100 * float(np.mean(np.concatenate(peaks) > zone)), 1),
        mean_peak=round(float(np.mean(np.concatenate(peaks))), 3),
        by_content={k: dict(settled_peak=round(float(np.mean([np.mean(r["cycle_maxima"][-5:]) for r in rows
                                                               if r["content"] == k])), 3),
                            spill_episodes=sum(r["spilled_particles"] > 0 for r in rows if r["content"] == k),
                            episodes=sum(r["content"] == k for r in rows),
                            **({"camera_minus_simulator": round(float(np.mean(bias)), 4)} if (bias := [
                                d for r in rows if r["content"] == k for d in camera_minus_simulator(r)]) else {}))
                    for k in kinds})


def spills_by_portion(rows: list[dict]) -> dict:
    """{content: [{particles: [lo, hi], episodes, spill_episodes}] for each third of its portions}."""
    out = {}
    for kind in sorted({r["content"] for r in rows}):
        mine = sorted((r for r in rows if r["content"] == kind), key=lambda r: r["particles"])
        out[kind] = [dict(particles=[third[0]["particles"], third[-1]["particles"]], episodes=len(third),
                          spill_episodes=sum(r["spilled_particles"] > 0 for r in third))
                     for third in (t.tolist() for t in np.array_split(np.array(mine, dtype=object), 3)) if third]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", type=Path)
    parser.add_argument("--zone", type=float, default=SPILL_ZONE, help="spill zone: peak displacement (simulator)")
    args = parser.parse_args()
    pooled: dict[str, list[dict]] = {}
    for path in args.files:
        table = json.loads(path.read_text())
        for method, rows in table["episodes"].items():
            pooled.setdefault(method, []).extend(rows)
            summary = table["methods"][method]  # what stirfry-eval summarised
            print(json.dumps(dict(file=str(path), method=method, seed=table["seed"],
                                  commit=rows[0].get("from_commit", table["commit"]),
                                  **{k: summary[k] for k in ("episodes", "success_pc", "spill_episodes", "final_abs_error")},
                                  **excursions(rows, args.zone))))
    for method, rows in pooled.items():
        print(json.dumps(dict(pooled_files=len(args.files), method=method, spills_by_portion=spills_by_portion(rows))))


if __name__ == "__main__":
    main()
