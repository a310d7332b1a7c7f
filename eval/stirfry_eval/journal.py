"""What a `stirfry-eval` run keeps as it goes, so that a stop loses no finished episode.

`--out/journal/` holds `run.json` (the run's setup: checkpoints, dataset, contents, episode length,
overrides) and one `<method>-<content index>.json` per finished episode, its scored row, each written
atomically as the episode finishes. `--shard K/N` runs a block of the contents (one machine's share), and
`--merge OUT...` takes the journals of a run's shards into one table. `--resume` reads them back and runs only the missing (method, content)
pairs: the rows are the ones an uninterrupted run computes (the episodes are seeded and the CPU simulation is
deterministic), so the table is the same. A journal is read only by a run of the same setup; a run into an
`--out` whose journal is unfinished is refused unless it resumes it (`--resume`) or discards it
(`--overwrite`). One run writes into an `--out` at a time (a lock on `--out/.lock`)."""

from __future__ import annotations

import json
import shutil
from contextlib import ExitStack
from pathlib import Path

from stirfry_tasks.files import LockedError, atomic_write, file_lock

FOLDER = "journal"
RUN_FILE = "run.json"


def journal_setup(args, setup: dict, overrides) -> dict:
    """What a journal's episodes depend on beyond the table's `setup`: the task, the dataset (replay reads it),
    the ACT checkpoint, the config overrides."""
    from .methods import checkpoint_fingerprint

    return dict(setup, task=args.task, dataset=str(Path(args.dataset).resolve()),
                act_sha256=None if args.act is None else checkpoint_fingerprint(args.act),
                overrides=[list(o) for o in overrides])


def covered_cases(journal: "RunJournal", args, methods: list[str], cases: list) -> list:
    """The cases this run covers: its block of them with `--shard K/N` (stirfry_datasets.shards), all of them
    otherwise, after taking in the episodes of the `--merge` runs; says what is kept and what is left to run."""
    from stirfry_datasets.shards import shard_block

    for other in args.merge or []:
        print(f"[stirfry-eval] merged {journal.adopt(other)} episodes from {other}")
    if args.shard is not None:
        cases = shard_block(cases, args.shard)
    kept = sum((m, c.index) in journal.done for m in methods for c in cases)
    if kept:
        print(f"[stirfry-eval] {kept} episodes kept in {journal.folder}, {len(methods) * len(cases) - kept} to run")
    return cases


def finish_run(journal: "RunJournal", args, argv: list[str] | None, setup: dict, methods: list[str], cases: list,
               order, summarise, commit: str, start: float, **fields) -> dict:
    """The run's table from its journal's rows (in the cases' order), with `fields` after its setup, merged into
    `--results` and written to `--out` (results.write_tables); then the journal is marked finished. -> the table."""
    import sys
    import time

    from .results import write_tables

    rows = {m: [journal.done[(m, c.index)] for c in cases] for m in methods}
    command = "stirfry-eval " + " ".join(argv if argv is not None else sys.argv[1:])

    def make_table(rows: dict, kept_commands: list[str]) -> dict:
        return dict(commands=kept_commands + [command], commit=commit, **setup, **shard_of(args), **fields,
                    minutes=round((time.time() - start) / 60, 1),
                    methods={m: summarise(r) for m, r in rows.items()}, episodes=rows)

    table = write_tables(args.out, args.results, setup, methods, rows, order, make_table)
    journal.finish()
    return table


def shard_of(args) -> dict:
    """What a table says of the shard it covers: {"shard": "K/N"}, or nothing for a whole run."""
    return {} if args.shard is None else dict(shard="{}/{}".format(*args.shard))


class JournalError(ValueError):
    """A journal this run cannot use, with what to do."""


class RunJournal:
    """The journal of one run into `out`; a context manager that holds `out`'s lock while open."""

    def __init__(self, out: Path, setup: dict, resume: bool = False, overwrite: bool = False):
        self.out, self.folder = Path(out), Path(out) / FOLDER
        self.setup = json.loads(json.dumps(setup))  # as it reads back from run.json
        self.resume, self.overwrite = resume, overwrite
        self._stack = ExitStack()
        self.done: dict[tuple[str, int], dict] = {}

    def __enter__(self) -> "RunJournal":
        try:
            self._stack.enter_context(file_lock(self.out / ".lock", wait=False, what="(another stirfry-eval run)"))
        except LockedError as exc:
            raise JournalError(f"--out {self.out} is being written by another stirfry-eval run ({exc}); wait for it "
                               "or give another --out") from None
        try:
            self._open()
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, *exc) -> bool:
        self._stack.close()
        return False

    def _open(self) -> None:
        run_file = self.folder / RUN_FILE
        previous = json.loads(run_file.read_text()) if run_file.is_file() else None
        episodes = _episode_files(self.folder) if previous is not None else {}
        if previous is not None and self.resume:
            differ = _differing(previous["setup"], self.setup)
            if differ:
                raise JournalError(f"--resume: the journal in {self.folder} is of another run (it differs in "
                                   f"{', '.join(differ)}); rerun that run's command with --resume, or pass "
                                   "--overwrite to discard its episodes")
            self.done = {key: json.loads(path.read_text()) for key, path in episodes.items()}
            return
        if previous is not None and not previous.get("finished") and episodes and not self.overwrite:
            raise JournalError(f"--out {self.out} holds {len(episodes)} finished episode(s) of an unfinished run "
                               f"({self.folder}); pass --resume to finish it, or --overwrite to discard them")
        if self.folder.exists():
            shutil.rmtree(self.folder)
        self.folder.mkdir(parents=True)
        self._write_run(finished=False)

    def _write_run(self, finished: bool) -> None:
        atomic_write(self.folder / RUN_FILE, json.dumps(dict(setup=self.setup, finished=finished), indent=2) + "\n")

    def adopt(self, other: Path) -> int:
        """Take the finished episodes of another run's `--out` (a shard of this run, `--shard K/N`) into this
        journal; its setup must be this run's. -> how many were new here."""
        run_file = Path(other) / FOLDER / RUN_FILE
        if not run_file.is_file():
            raise JournalError(f"--merge {other}: no {FOLDER}/{RUN_FILE}; give the --out of a stirfry-eval run")
        differ = _differing(json.loads(run_file.read_text())["setup"], self.setup)
        if differ:
            raise JournalError(f"--merge {other}: that run differs from this one in {', '.join(differ)}; merge the "
                               "shards of one command (the same arguments but --shard and --out)")
        new = [(key, path) for key, path in _episode_files(Path(other) / FOLDER).items() if key not in self.done]
        for (method, index), path in new:
            self.record(method, index, json.loads(path.read_text()))
        return len(new)

    def record(self, method: str, index: int, row: dict) -> None:
        """Keep one finished episode's row (atomically)."""
        atomic_write(self.folder / f"{method}-{index:03d}.json", json.dumps(row) + "\n")
        self.done[(method, index)] = json.loads(json.dumps(row))

    def finish(self) -> None:
        """Mark the run finished: a later run into `out` may replace the journal without --overwrite."""
        self._write_run(finished=True)


def _episode_files(folder: Path) -> dict[tuple[str, int], Path]:
    """{(method, content index): its file} of a journal folder."""
    out = {}
    for path in sorted(folder.glob("*-*.json")):
        method, index = path.stem.rsplit("-", 1)
        out[(method, int(index))] = path
    return out


def _differing(theirs: dict, ours: dict) -> list[str]:
    """The setup keys in which two runs differ."""
    return sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
