"""Does the closed loop's displacement target depend on the portion? What the demonstrations say, as the policy
learns it (`feedback.fit_portion_target`, `leader_data.demonstration_measures`).

Per dataset: each train-split demonstration's portion cue (the top camera's coverage of the rim's interior at
rest, before the first push) against the mean of its per-cycle maxima of the simulator's displacement; the
least-squares line (scipy.stats.linregress) with its 95 % interval and p-value, and the slope the policy keeps
(p < `feedback.PORTION_SIGNIFICANCE`, else 0: the constant target).

Beside them, from `benchmarks/results/portion_demonstrator.json`, the same cooks at four portions each (the
demonstrator's controlled sweep, the cue there the portion itself in rice grains' volume): what a dataset with
each cook at several portions would show.

Writes benchmarks/results/portion_target.json and portion_target.png.
Usage: python benchmarks/portion_target.py [--dataset outputs/portion_data outputs/single_data]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from bench_common import save_result

RESULTS = Path(__file__).parent / "results" / "portion_target.json"
SWEEP = Path(__file__).parent / "results" / "portion_demonstrator.json"


def line(x: list[float], y: list[float]) -> dict:
    """The least-squares line of y on x: slope, its 95 % interval, intercept, p-value."""
    from scipy import stats

    fit = stats.linregress(x, y)
    half = stats.t.ppf(0.975, len(x) - 2) * fit.stderr
    return dict(slope=round(float(fit.slope), 5), slope_ci95=[round(float(fit.slope - half), 5), round(float(fit.slope + half), 5)],
                intercept=round(float(fit.intercept), 4), p_value=round(float(fit.pvalue), 4), points=len(x))


def dataset_fit(root: Path) -> dict:
    from stirfry_datasets.record import read_splits
    from stirfry_policy.structured_transformer.leader_data import demonstration_measures

    measures = demonstration_measures(root, f"local/{root.name}")
    episodes = {r["episode_index"]: r for r in read_splits(root)["episodes"]}
    points = [dict(episode=e, content=episodes[e]["content"], portion_grains=episodes[e].get("portion_grains"),
                   cue=round(cue, 4), mean_cycle_maximum=round(peak, 4)) for e, cue, peak in measures.portion_points]
    fit = measures.portion
    return dict(dataset=str(root), demonstrations=fit.demonstrations, cue_range=[round(fit.cue_low, 4), round(fit.cue_high, 4)],
                kept_slope=round(fit.slope, 5), simulator_target=round(measures.simulator_target, 4),
                line=line([p["cue"] for p in points], [p["mean_cycle_maximum"] for p in points]) if len(points) > 2 else None,
                points=points)


def sweep_fit() -> dict | None:
    """The demonstrator's controlled sweep: the same cooks at each portion, the portion as the cue."""
    if not SWEEP.exists():
        return None
    rows = [r for r in json.loads(SWEEP.read_text())["episodes"] if r["method"] == "portion_rule"]
    return dict(source=SWEEP.name, episodes=len(rows), cue="portion_grains", measure="max_displacement",
                line=line([r["grains"] for r in rows], [r["max_displacement"] for r in rows]))


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for fit, colour in zip(result["datasets"], ("tab:blue", "tab:orange", "tab:green")):
        cue = np.array([p["cue"] for p in fit["points"]])
        peak = np.array([p["mean_cycle_maximum"] for p in fit["points"]])
        name = Path(fit["dataset"]).name
        ax.scatter(cue, peak, color=colour, label=f"{name}: demonstrations")
        if fit["line"]:
            xs = np.linspace(cue.min(), cue.max(), 20)
            ax.plot(xs, fit["line"]["intercept"] + fit["line"]["slope"] * xs, "--", color=colour,
                    label=f"{name}: fitted, p = {fit['line']['p_value']:.2f}")
        ax.axhline(fit["simulator_target"], color=colour, lw=0.8,
                   label=f"{name}: kept target (slope {fit['kept_slope']:g})")
    ax.set_xlabel("portion cue: camera coverage of the rim's interior at rest")
    ax.set_ylabel("mean per-cycle maximum of δ (simulator)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, nargs="+", default=[Path("outputs/portion_data"), Path("outputs/single_data")])
    args = parser.parse_args()
    missing = [str(d) for d in args.dataset if not (d / "meta" / "info.json").exists()]
    if missing:
        parser.error(f"--dataset {', '.join(missing)}: no LeRobot dataset there (make it with the recipes in docs/results.md)")
    from stirfry_policy.feedback import PORTION_SIGNIFICANCE

    result = dict(significance=PORTION_SIGNIFICANCE, datasets=[dataset_fit(d) for d in args.dataset], controlled_sweep=sweep_fit())
    save_result(RESULTS, result)
    plot(result, RESULTS.with_suffix(".png"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
