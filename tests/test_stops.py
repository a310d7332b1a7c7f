"""What survives a stop: atomic writes under a full disk, the locks two runs take, and stirfry-eval's journal
(the runs that are killed and resumed are in test_lerobot.py and test_datasets.py)."""

import errno
import json
import multiprocessing
import os
import time

import pytest

from stirfry_eval.journal import JournalError, RunJournal
from stirfry_eval.results import write_tables
from stirfry_tasks.files import LockedError, atomic_write, file_lock


def test_a_full_disk_leaves_the_old_file_whole_and_no_temporary_file(tmp_path, monkeypatch):
    target = tmp_path / "results.json"
    target.write_text('{"old": true}\n')

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError, match=f"no space left on the device to write {target}"):
        atomic_write(target, '{"new": true}\n')
    assert target.read_text() == '{"old": true}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]


def _hold_lock(path, ready, release):
    with file_lock(path):
        ready.set()
        release.wait(30)


def test_a_lock_held_by_another_process_is_refused_with_its_holder(tmp_path):
    ctx = multiprocessing.get_context("spawn")
    ready, release = ctx.Event(), ctx.Event()
    holder = ctx.Process(target=_hold_lock, args=(tmp_path / ".lock", ready, release))
    holder.start()
    try:
        assert ready.wait(60)
        with pytest.raises(LockedError, match=f"held by process {holder.pid}"):
            with file_lock(tmp_path / ".lock", wait=False):
                pass
    finally:
        release.set()
        holder.join(30)
    with file_lock(tmp_path / ".lock", wait=False):  # free once the holder is done
        pass


SETUP = dict(seed=0, contents=2, episode_length=40, policy_sha256="abc")


def test_the_journal_keeps_rows_and_refuses_to_drop_an_unfinished_run(tmp_path):
    with RunJournal(tmp_path, SETUP) as journal:
        journal.record("replay", 0, dict(success=True, value=0.1 + 0.2))
    with pytest.raises(JournalError, match="1 finished episode.*pass --resume to finish it, or --overwrite"):
        with RunJournal(tmp_path, SETUP):
            pass
    with pytest.raises(JournalError, match="differs in episode_length"):
        with RunJournal(tmp_path, dict(SETUP, episode_length=80), resume=True):
            pass
    with RunJournal(tmp_path, SETUP, resume=True) as journal:
        assert journal.done == {("replay", 0): dict(success=True, value=0.1 + 0.2)}  # floats read back exactly
        journal.record("replay", 1, dict(success=False, value=1.0))
        journal.finish()
    with RunJournal(tmp_path, SETUP) as journal:  # a finished run's journal is replaced without asking
        assert journal.done == {}
    with RunJournal(tmp_path, SETUP, overwrite=True) as journal:
        assert journal.done == {}


def test_two_runs_into_one_out_folder_at_once_are_refused(tmp_path):
    with RunJournal(tmp_path, SETUP):
        with pytest.raises(JournalError, match="being written by another stirfry-eval run"):
            with RunJournal(tmp_path, SETUP):
                pass


def _merge(out, results, method, delay):
    """One run's end: merge its rows into `results`, pausing `delay` s between reading the kept rows and writing."""
    import stirfry_eval.results as results_module

    read = results_module.previous_rows

    def slow_read(*args):
        kept = read(*args)
        time.sleep(delay)
        return kept

    results_module.previous_rows = slow_read
    rows = {method: [dict(content="rice", success=True, from_run=method)]}
    write_tables(out, results, SETUP, [method], rows, ["closed_loop", "act"],
                 lambda rows, commands: dict(SETUP, commands=commands + [method], commit="test", episodes=rows))


def test_two_runs_merging_into_one_results_file_at_once_keep_each_others_rows(tmp_path):
    results = tmp_path / "table.json"
    ctx = multiprocessing.get_context("fork")
    first = ctx.Process(target=_merge, args=(tmp_path / "a", results, "closed_loop", 1.5))
    second = ctx.Process(target=_merge, args=(tmp_path / "b", results, "act", 0.0))
    first.start()
    time.sleep(0.5)  # the first has read the (empty) file and not yet written: the second's read comes now
    second.start()
    for p in (first, second):
        p.join(60)
        assert p.exitcode == 0
    table = json.loads(results.read_text())
    assert list(table["episodes"]) == ["closed_loop", "act"]
    assert table["commands"] == ["closed_loop", "act"]


def test_a_background_stage_of_make_demo_keeps_its_time_and_fails_the_demo_with_its_log(tmp_path, capsys):
    import sys

    from stirfry_eval.demo import Stages, joined, sh_background

    stages = Stages()
    code = "import sys, time; time.sleep(0.3); print('the last words'); sys.exit({})"
    ok_log, bad_log = tmp_path / "ok.log", tmp_path / "bad.log"
    ok, ok_waiter = stages.beside(5, "fine", "a stage", lambda: sh_background(sys.executable, "-c", code.format(0),
                                                                             log=ok_log, threads=1))
    bad, bad_waiter = stages.beside(6, "broken", "another", lambda: sh_background(sys.executable, "-c", code.format(3),
                                                                                 log=bad_log, threads=1))
    joined(ok, ok_waiter, ok_log)
    assert stages.seconds["fine"] >= 0.3 and ok_log.read_text() == "the last words\n"
    with pytest.raises(SystemExit, match="failed \\(3\\); .*bad.log ends:\nthe last words"):
        joined(bad, bad_waiter, bad_log)
    assert "[demo] 5/6 a stage" in capsys.readouterr().out
