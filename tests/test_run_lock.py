"""hip_jax.runs.run_lock: one writer per run folder; a lock of a process that is gone (this
host: pid dead or reused; another host: heartbeat too old) is taken over with a warning. Host-side
only, nothing compiles."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time

import pytest

from hip_jax.runs import run_lock
from hip_jax.runs.run_lock import LOCK, RunLockedError, StaleLockWarning


def _write_lock(folder, **fields):
    record = dict(pid=os.getpid(), host=socket.gethostname(), started_at=None,
                  since="earlier", token="theirs")
    record.update(fields)
    (folder / LOCK).write_text(json.dumps(record))
    return record


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_second_writer_is_refused_naming_the_holder_and_release_frees_the_folder(tmp_path):
    with run_lock.acquire(tmp_path) as lock:
        assert lock.held()
        holder = json.loads((tmp_path / LOCK).read_text())
        assert holder["pid"] == os.getpid() and holder["host"] == socket.gethostname()
        with pytest.raises(RunLockedError, match=f"in use by pid {os.getpid()} on host "
                                                 f"{socket.gethostname()}"):
            run_lock.acquire(tmp_path)
    assert not (tmp_path / LOCK).exists()
    assert sorted(os.listdir(tmp_path)) == []  # no temporary file left behind
    run_lock.acquire(tmp_path).release()  # free again


def test_a_lock_of_a_dead_process_on_this_host_is_taken_over(tmp_path):
    pid = _dead_pid()
    _write_lock(tmp_path, pid=pid)
    with pytest.warns(StaleLockWarning, match=f"pid {pid} on host .*not running"):
        lock = run_lock.acquire(tmp_path)
    assert json.loads((tmp_path / LOCK).read_text())["pid"] == os.getpid()
    lock.release()


def test_a_reused_pid_is_not_the_holder(tmp_path):
    """A live pid that started at another time than the lock's holder is another process."""
    _write_lock(tmp_path, pid=os.getpid(), started_at="1")
    with pytest.warns(StaleLockWarning, match="another process"):
        run_lock.acquire(tmp_path).release()
    _write_lock(tmp_path, pid=os.getpid(), started_at=run_lock._start_time(os.getpid()))
    with pytest.raises(RunLockedError):  # the same process: held
        run_lock.acquire(tmp_path)


def test_other_hosts_hold_the_lock_until_their_heartbeat_is_stale(tmp_path):
    _write_lock(tmp_path, host="elsewhere", pid=1)
    with pytest.raises(RunLockedError, match="pid 1 on host elsewhere"):
        run_lock.acquire(tmp_path)
    old = time.time() - run_lock.STALE_AFTER_S - 5
    os.utime(tmp_path / LOCK, (old, old))
    with pytest.warns(StaleLockWarning, match="heartbeat is .* s old"):
        run_lock.acquire(tmp_path).release()


def test_the_heartbeat_refreshes_the_lock_and_a_lost_lock_is_not_deleted(tmp_path):
    lock = run_lock.acquire(tmp_path, heartbeat_s=0.05)
    old = time.time() - 1000
    os.utime(tmp_path / LOCK, (old, old))
    deadline = time.time() + 10
    while (tmp_path / LOCK).stat().st_mtime < old + 500 and time.time() < deadline:
        time.sleep(0.05)
    assert (tmp_path / LOCK).stat().st_mtime > old + 500
    # another process took the lock over (it judged this one stale): not ours to delete
    _write_lock(tmp_path, token="other")
    assert not lock.held()
    lock.release()
    assert json.loads((tmp_path / LOCK).read_text())["token"] == "other"


def test_an_unwritable_folder_raises_oserror(tmp_path):
    with pytest.raises(OSError):
        run_lock.acquire(tmp_path / "missing")


def test_with_several_processes_process_0_holds_the_lock_and_the_others_follow_it(
        tmp_path, monkeypatch):
    """``Run._take_folder`` on process 1 of 2 takes no lock and does not refuse a folder that
    process 0 holds; it refuses when process 0 could not take it (one tiny gather decides)."""
    import types

    import jax

    from hip_jax.runs import runner

    held = run_lock.acquire(tmp_path)  # process 0's lock (here: this process)
    run = types.SimpleNamespace(run_dir=tmp_path)
    monkeypatch.setattr(jax, "process_count", lambda: 2)
    monkeypatch.setattr(jax, "process_index", lambda: 1)
    gathered = []

    def gather(x, name):
        gathered.append(name)
        return [1, int(x[0])]  # process 0 holds it

    monkeypatch.setattr(runner, "_to_host", gather)
    assert runner.Run._take_folder(run) is None and gathered == [f"{tmp_path}/lock"]
    monkeypatch.setattr(runner, "_to_host", lambda x, name: [0, int(x[0])])
    with pytest.raises(runner.RunFolderError, match="process 0 could not take it"):
        runner.Run._take_folder(run)
    monkeypatch.setattr(jax, "process_index", lambda: 0)  # process 0 itself: refused, named
    monkeypatch.setattr(runner, "_to_host", lambda x, name: [int(x[0]), 1])
    with pytest.raises(RunLockedError, match=f"pid {os.getpid()}"):
        runner.Run._take_folder(run)
    held.release()
