"""The results file of `stirfry-eval` (the committed `benchmarks/results/closed_loop*.json`): writing it,
keeping the rows of methods a run did not evaluate, and printing its table.

Results files are written atomically (stirfry_tasks.files.atomic_write). The merge into `--results` (read the
rows to keep, write the table) happens under a lock on `<results>.lock`, so two runs that merge into the same
file at once each keep the other's rows."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

from stirfry_tasks.files import atomic_write, file_lock


# Field names of results files before they said what they hold (the old keys stay readable):
# an episode's `max_spatula_wok_force_N` is its peak; a summary's is the mean of its episodes' peaks.
OLD_EPISODE_KEYS = {"max_spatula_wok_force_N": "peak_spatula_wok_force_N"}
OLD_SUMMARY_KEYS = {"max_spatula_wok_force_N": "mean_episode_peak_spatula_wok_force_N"}


def upgraded(record: dict, renames: dict[str, str]) -> dict:
    """`record` with its old keys under their new names (a record that has the new name keeps it)."""
    out = {}
    for key, value in record.items():
        new = renames.get(key)
        if new is None:
            out[key] = value
        elif new not in record:
            out[new] = value
    return out


def read_table(path: Path) -> dict:
    """A stirfry-eval results file, its summaries and episode rows under the current field names."""
    table = json.loads(Path(path).read_text())
    if "methods" in table:
        table["methods"] = {m: upgraded(s, OLD_SUMMARY_KEYS) for m, s in table["methods"].items()}
    if "episodes" in table:
        table["episodes"] = {m: [upgraded(r, OLD_EPISODE_KEYS) for r in rows] for m, rows in table["episodes"].items()}
    return table


def save_json(obj, path: Path) -> None:
    """Write `obj` as JSON atomically (a temporary file beside it, then renamed over it)."""
    atomic_write(Path(path), json.dumps(obj, indent=2) + "\n")


def previous_rows(path: Path | None, setup: dict, methods: list[str]) -> tuple[dict[str, list[dict]], list[str]]:
    """Rows of the methods this run did not evaluate, and the commands that made them, from an earlier
    results file with the same setup: the same checkpoint (`policy_sha256`), contents and target (so `--methods act`
    adds ACT to a table without rerunning the others)."""
    if path is None or not path.exists():
        return {}, []
    old = read_table(path)
    # `simulation` is only in a batched run's setup: a one-by-one CPU run's rows never meet a batched run's
    if any(old.get(k) != v for k, v in setup.items()) or old.get("simulation") != setup.get("simulation"):
        return {}, []
    kept = {m: [{**r, "from_commit": r.get("from_commit", old["commit"])} for r in rows]
            for m, rows in old["episodes"].items() if m not in methods}
    return kept, old.get("commands", []) if kept else []


def write_tables(out: Path, results: Path | None, setup: dict, methods: list[str], rows: dict[str, list[dict]],
                 order, make_table: Callable[[dict[str, list[dict]], list[str]], dict]) -> dict:
    """Merge this run's `rows` with the rows `results` keeps (`previous_rows`), in the order of `order`, into
    `make_table(rows, kept_commands)`, and write it to `out`/results.json and to `results`; the read and the
    write of `results` under its lock. -> the table."""
    def merged(kept: dict, kept_commands: list[str]) -> dict:
        return make_table({m: kept.get(m) or rows[m] for m in order if m in kept or m in rows}, kept_commands)

    if results is None:
        table = merged({}, [])
    else:
        with file_lock(results.with_name(results.name + ".lock")):
            table = merged(*previous_rows(results, setup, methods))
            save_json(table, results)
    save_json(table, Path(out) / "results.json")
    return table


def print_table(table: dict) -> None:
    print(f"[stirfry-eval] {table['contents']} contents, target delta {table['target_displacement']} "
          f"+- {table['tolerance']} (camera {table['target_displacement_camera']}), {table['minutes']} min")
    print(f"  {'method':<22} {'success':>8} {'95% CI':>11} {'<=3 rnds':>8} {'rounds':>6} {'|d-t|':>6} {'spill':>5} "
          f"{'peak N':>7} {'nDTW':>7} {'unreached':>9} {'contact':>7} {'heat CV':>7} {'mixing':>6}")
    for m, s in table["methods"].items():
        ci = "{:.0f}-{:.0f}%".format(*s["success_pc_ci95"])
        print(f"  {m:<22} {s['success_pc']:>7}% {ci:>11} {s['success_within_3_rounds_pc']:>7}% {str(s['mean_rounds_to_success']):>6} "
              f"{str(s['final_abs_error']):>6} {s['spill_episodes']:>5} {str(s['mean_episode_peak_spatula_wok_force_N']):>7} "
              f"{str(s['coordination_ndtw']):>7} {s.get('unreached_steps', 0):>9} {str(s.get('spatula_contact_share')):>7} "
              f"{str(s.get('heat_exposure_cv')):>7} {str(s.get('mixing_index')):>6}")
