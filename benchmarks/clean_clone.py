"""`make test` as CI runs it (`.ci/run`): a clean clone of this commit, bootstrapped from nothing, then the suite.

The clone gets its own venv and, by default, empty caches: uv's and pip's wheels, the generated meshes
(`STIRFRY_CACHE`), Mesa's shader cache, Hugging Face's and matplotlib's, all under a temporary folder, so the
stack is downloaded and every cache filled as on a fresh machine. What it cannot undo is the machine's own
system packages: the Vulkan driver and FFmpeg the bootstrap would install with apt on a bare Debian are already
there. Goal (issue 35): `make test` in <= 8 min on a fresh 2-core machine, bootstrap included.

`--baseline REV` also times a clean clone of commit REV, the same way, in the same run (each clone its own empty
caches), so a change's effect is read beside the machine's state of the moment; `--rounds K` repeats the pair
with the order alternating (REV first in rounds 1, 4, 5, 8, ...: ABBA), and the figures are the rounds' medians.

Usage: python benchmarks/clean_clone.py [--warm-caches] [--baseline REV [--rounds K]]
Writes benchmarks/results/clean_clone.json.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from bench_common import save_result

RESULTS = Path(__file__).parent / "results" / "clean_clone.json"
REPO = Path(__file__).resolve().parents[1]
GOAL_MINUTES = 8.0


def timed(cmd: list[str], cwd: Path, env: dict, log: Path) -> float:
    """Seconds `cmd` took; its output goes to `log`; a failure raises with the log's tail."""
    start = time.perf_counter()
    with log.open("w") as out:
        done = subprocess.run(cmd, cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        kept = REPO / "outputs" / f"clean_clone_failed_{log.name}"  # the clone's folder goes with the run
        kept.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(log, kept)
        raise SystemExit(f"clean_clone: `{' '.join(cmd)}` failed ({done.returncode}); its whole output is in {kept}, "
                         "which ends:\n" + log.read_text()[-3000:])
    return seconds


def clean_run(tmp: Path, rev: str | None, warm_caches: bool) -> dict:
    """A clean clone of `rev` (this commit when None) in `tmp`, bootstrapped, then `make test`: the seconds of each."""
    clone = tmp / "stirfry"
    subprocess.run(["git", "clone", "--quiet", str(REPO), str(clone)], check=True)
    if rev is not None:
        subprocess.run(["git", "checkout", "--quiet", rev], cwd=clone, check=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith("VIRTUAL_ENV")}
    if not warm_caches:
        caches = tmp / "caches"
        env.update(XDG_CACHE_HOME=str(caches), UV_CACHE_DIR=str(caches / "uv"), PIP_CACHE_DIR=str(caches / "pip"),
                   STIRFRY_CACHE=str(caches / "stirfry"), MESA_SHADER_CACHE_DIR=str(caches / "mesa"),
                   HF_HOME=str(caches / "huggingface"), MPLCONFIGDIR=str(caches / "matplotlib"))
    name = rev or "this commit"
    bootstrap = timed(["bash", "scripts/bootstrap.sh"], clone, env, tmp / "bootstrap.log")
    print(f"{name}: bootstrap {bootstrap:.0f} s", flush=True)
    test = timed(["make", "test"], clone, env, tmp / "test.log")
    summaries = re.findall(r"=+ (.*(?:passed|failed).*) in [\d.]+s", (tmp / "test.log").read_text())
    summary = summaries[-1] if summaries else None
    print(f"{name}: make test {test:.0f} s ({summary or 'no pytest summary'})", flush=True)
    return dict(bootstrap_s=round(bootstrap, 1), make_test_s=round(test, 1),
                total_min=round((bootstrap + test) / 60, 2), pytest_summary=summary)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warm-caches", action="store_true", help="keep this machine's caches (the stack's wheels "
                        "already downloaded, meshes generated): a clean clone on a used machine")
    parser.add_argument("--baseline", metavar="REV", help="also time a clean clone of commit REV, the same way")
    parser.add_argument("--rounds", type=int, default=1, help="with --baseline: rounds of the pair, in ABBA order")
    args = parser.parse_args()
    if args.rounds < 1 or (args.rounds > 1 and not args.baseline):
        raise SystemExit("clean_clone: --rounds takes a count >= 1, and more than one round needs --baseline REV")
    rev = None
    if args.baseline:
        found = subprocess.run(["git", "rev-parse", "--short", args.baseline], cwd=REPO, capture_output=True, text=True)
        if found.returncode != 0:
            raise SystemExit(f"clean_clone: --baseline {args.baseline!r} is not a commit of {REPO} ({found.stderr.strip()})")
        rev = found.stdout.strip()
    runs: dict[str | None, list[dict]] = {rev: [], None: []} if rev else {None: []}
    for r in range(args.rounds):
        order = [rev, None] if rev and r % 4 in (0, 3) else [None, rev] if rev else [None]
        for which in order:
            with tempfile.TemporaryDirectory(prefix="stirfry-clean-clone-") as tmp:
                runs[which].append(clean_run(Path(tmp), which, args.warm_caches))

    def median(rows: list[dict]) -> dict:
        keys = ("bootstrap_s", "make_test_s", "total_min")
        return {k: round(statistics.median(row[k] for row in rows), 2 if k == "total_min" else 1) for k in keys} | dict(
            pytest_summary=rows[-1]["pytest_summary"], rounds=[{k: row[k] for k in keys} for row in rows])

    baseline = dict(commit=rev, **median(runs[rev])) if rev else None
    save_result(RESULTS, dict(caches="warm" if args.warm_caches else "cold", cpu_cores=os.cpu_count(),
                              **median(runs[None]), goal_min=GOAL_MINUTES, baseline=baseline,
                              order="ABBA, the baseline first in round 1" if rev and args.rounds > 1 else None))


if __name__ == "__main__":
    main()
