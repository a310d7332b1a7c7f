"""The commit stamp every results file carries, defined once: the short hash of HEAD, with "+dirty" when the
working tree has uncommitted changes to tracked files other than the results and the documents (a table made so
is not the code of the commit it names; a results file being rewritten, or README.md and docs/ being edited beside
a run, is not code: nothing runs them)."""

from __future__ import annotations

import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def commit_stamp(repo: Path = REPO) -> str:
    """"abc1234", "abc1234+dirty", or "unknown" outside a git checkout."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=repo).stdout.strip()

    head = git("rev-parse", "--short", "HEAD")
    if not head:
        return "unknown"
    changed = git("status", "--porcelain", "--untracked-files=no", "--", ".", ":!benchmarks/results", ":!README.md", ":!docs")
    return head + ("+dirty" if changed else "")
