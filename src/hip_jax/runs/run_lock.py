"""One writer per run folder: ``RUN_DIR/run.lock``.

Described in full in ``docs/runs.md`` ("The run lock").
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
import uuid
import warnings
from pathlib import Path

from hip_jax.run_folder import RunFolderError

LOCK = "run.lock"
HEARTBEAT_S = 30.0
STALE_AFTER_S = 600.0


class RunLockedError(RunFolderError):
    """Another live process holds the run folder."""


class StaleLockWarning(UserWarning):
    """A lock left by a process that is gone was taken over."""


def _start_time(pid: int) -> str | None:
    """The start time of process ``pid`` (``/proc/<pid>/stat`` field 22; None where there is no
    ``/proc`` or no such process): a pid and its start time name one process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[-1].split()[19]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def holder_gone(holder: dict, mtime: float, now: float | None = None) -> str | None:
    """Why the lock of ``holder`` (its JSON content; ``mtime``: its last heartbeat) is stale,
    or None when its holder may still run."""
    now = time.time() if now is None else now
    if holder.get("host") == socket.gethostname():
        pid = holder.get("pid")
        if not isinstance(pid, int) or not _alive(pid):
            return f"process {pid} is not running"
        started = holder.get("started_at")
        now_started = _start_time(pid)
        if started and now_started and started != now_started:
            return f"process {pid} is another process than the one that took the lock"
        return None
    age = now - mtime
    if age > STALE_AFTER_S:
        return f"its heartbeat is {age:.0f} s old (stale after {STALE_AFTER_S:.0f} s)"
    return None


def describe(holder: dict) -> str:
    return f"pid {holder.get('pid')} on host {holder.get('host')}"


class RunLock:
    """The held lock of one run folder; :meth:`release` (or leaving the ``with`` block) gives
    it back."""

    def __init__(self, path: Path, token: str, heartbeat_s: float = HEARTBEAT_S):
        self.path, self.token = path, token
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, args=(heartbeat_s,), daemon=True,
                                        name="hip_jax-run-lock")
        self._thread.start()

    def _beat(self, every: float) -> None:
        while not self._stop.wait(every):
            try:
                if self.held():
                    os.utime(self.path)
            except OSError:  # a full or flaky disk: the run's own writes will say so
                pass

    def held(self) -> bool:
        """Whether the lock file is still this holder's (not taken over as stale)."""
        return (_read(self.path) or {}).get("token") == self.token

    def release(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        try:
            if self.held():
                self.path.unlink()
        except OSError:
            pass

    def __enter__(self) -> RunLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _read(path: Path) -> dict | None:
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def _create(tmp: Path, path: Path, record: dict) -> None:
    """Create ``path`` with ``record`` at once, ``FileExistsError`` if it exists: a hard link
    of the written ``tmp``, or, where links are not supported, an exclusive create."""
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise
    except OSError:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(record))


def acquire(run_dir: str | os.PathLike, heartbeat_s: float = HEARTBEAT_S) -> RunLock:
    """Take the lock of ``run_dir`` (which must exist): :class:`RunLockedError` when a live
    process holds it; an ``OSError`` when the folder cannot be written."""
    path = Path(run_dir) / LOCK
    token = uuid.uuid4().hex
    record = dict(pid=os.getpid(), host=socket.gethostname(), started_at=_start_time(os.getpid()),
                  since=time.strftime("%Y-%m-%dT%H:%M:%S%z"), token=token)
    tmp = path.with_name(f"{LOCK}.{token}.tmp")
    tmp.write_text(json.dumps(record))
    try:
        for _ in range(3):  # a few tries: another process may take over a stale lock meanwhile
            try:
                _create(tmp, path, record)
                return RunLock(path, token, heartbeat_s)
            except FileExistsError:
                pass
            holder = _read(path)
            try:
                mtime = path.stat().st_mtime
            except FileNotFoundError:  # released in between: try again
                continue
            if holder is None:  # unreadable: a lock is written whole, so not one of ours
                holder = {}
            why = holder_gone(holder, mtime)
            if why is None:
                raise RunLockedError(
                    f"run folder {run_dir} is in use by {describe(holder)} (since "
                    f"{holder.get('since')}; {path}): wait for it to finish, or stop it")
            # set the stale lock aside under a unique name (one taker wins), then check it is the
            # one judged stale, not a fresh lock that another taker put in place meanwhile
            aside = path.with_name(f"{LOCK}.{token}.stale")
            try:
                os.rename(path, aside)
            except FileNotFoundError:
                continue
            if (_read(aside) or {}).get("token") != holder.get("token"):
                try:
                    os.link(aside, path)  # not ours to take: put it back
                except FileExistsError:
                    pass
                aside.unlink(missing_ok=True)
                continue
            aside.unlink(missing_ok=True)
            warnings.warn(f"run folder {run_dir}: taking over the lock of {describe(holder)}: "
                          f"{why}", StaleLockWarning, stacklevel=2)
        raise RunLockedError(f"run folder {run_dir}: could not take its lock {path} (other "
                             "processes keep taking it): try again")
    finally:
        tmp.unlink(missing_ok=True)
