"""How the suite's commands write files that must survive a stop: atomically (a temporary file beside the
target, flushed to disk, then renamed over it, so a reader sees the old file or the new one, never half of
one), and under an advisory lock where two runs may write the same file; and how a long run stops on SIGTERM
as it does on Ctrl-C, cleaning up after itself."""

from __future__ import annotations

import errno
import fcntl
import os
import signal
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

CACHE = Path(os.environ.get("STIRFRY_CACHE", Path.home() / ".cache" / "stirfry"))  # generated URDFs and meshes


def atomic_write(path: Path, data: bytes | str) -> None:
    """Write `data` to `path` atomically. On any failure (a full disk, a signal) the temporary file is removed
    and `path` keeps what it held; a full disk raises an OSError that names `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")  # one per process: concurrent writers never share it
    payload = data.encode() if isinstance(data, str) else data
    try:
        with open(tmp, "wb") as f:
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
            raise OSError(errno.ENOSPC, f"no space left on the device to write {path}; free some and run again "
                                        "(the file keeps what it held)") from exc
        raise


class LockedError(RuntimeError):
    """Another process holds the lock."""


@contextmanager
def file_lock(path: Path, wait: bool = True, what: str = "") -> Iterator[None]:
    """Hold an exclusive advisory lock on `path` (created if missing) for the block. With `wait=False`, a lock
    another process holds raises LockedError naming that process (`what` says what it is doing)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "unknown"
            raise LockedError(f"{path}: held by process {holder}{' ' + what if what else ''}") from None
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


_stop_signal: list[int] = []  # the SIGTERM received inside `terminate_raises`, kept in case its exception was lost


@contextmanager
def terminate_raises() -> Iterator[None]:
    """SIGTERM raises SystemExit(128 + 15) inside the block (as SIGINT raises KeyboardInterrupt), so a run's
    `finally` cleans up; the previous handler comes back afterwards. Main thread only (Python's rule). Python
    drops an exception raised while an object's `__del__` runs (SAPIEN's scenes finalise so), so a signal that
    lands there is raised again 50 ms later (SIGALRM), and kept for `raise_if_stopped` as well."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def raise_exit(signum, frame):
        if signum != signal.SIGALRM:
            _stop_signal.append(signum)
        if _in_finaliser(frame):
            signal.signal(signal.SIGALRM, raise_exit)  # only now: pytest-timeout and others use SIGALRM too
            signal.setitimer(signal.ITIMER_REAL, 0.05)
            return
        raise SystemExit(128 + _stop_signal[0])

    previous = signal.signal(signal.SIGTERM, raise_exit)
    _stop_signal.clear()
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
        _stop_signal.clear()


def _in_finaliser(frame) -> bool:
    while frame is not None:
        if frame.f_code.co_name == "__del__":
            return True
        frame = frame.f_back
    return False


def raise_if_stopped() -> None:
    """Raise the SystemExit of a SIGTERM received inside `terminate_raises` whose exception was lost."""
    if _stop_signal:
        raise SystemExit(128 + _stop_signal[0])
