"""hip_jax.runs.preemption: the first SIGTERM/SIGINT asks the run to stop (one line on
stderr), a second ends the process at once, the previous handlers come back, several processes
agree on the signal; and the commands' exit codes for a preempted run. Nothing compiles (the
runner's own stop at a chunk boundary is tested end to end in test_runner.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import jax
import pytest

from hip_jax.cli import run as run_command
from hip_jax.cli import sweep
from hip_jax.runs import preemption, runner
from hip_jax.runs.preemption import Preempted


def _wait(stop, timeout=10.0):
    deadline = time.time() + timeout
    while not stop.requested and time.time() < deadline:
        time.sleep(0.01)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_requests_a_stop_and_the_handlers_come_back(signum, capfd):
    before = {s: signal.getsignal(s) for s in preemption.SIGNALS}
    with preemption.catch_signals() as stop:
        assert not stop.requested
        with preemption.catch_signals() as inner:  # nested (a sweep's run): the same request
            assert inner is stop
        os.kill(os.getpid(), signum)
        _wait(stop)
        assert stop.signum == signum
    assert {s: signal.getsignal(s) for s in preemption.SIGNALS} == before
    err = capfd.readouterr().err
    assert f"{signal.Signals(signum).name} received: stopping after the current chunk" in err
    assert "again to stop at once" in err
    assert Preempted(signum, 1, 3).exit_code == {signal.SIGTERM: 143, signal.SIGINT: 130}[signum]


def test_no_handlers_outside_the_main_thread():
    before = signal.getsignal(signal.SIGTERM)
    seen = []

    def body():
        with preemption.catch_signals() as stop:
            seen.append((stop.requested, signal.getsignal(signal.SIGTERM)))

    thread = threading.Thread(target=body)
    thread.start()
    thread.join()
    assert seen == [(False, before)]


_CHILD = textwrap.dedent("""
    import sys, time
    from hip_jax.runs import preemption
    with preemption.catch_signals() as stop:
        print("ready", flush=True)
        time.sleep(120)  # a long call: the second signal must not wait for it
    """)


def test_a_second_signal_ends_the_process_at_once():
    proc = subprocess.Popen([sys.executable, "-c", _CHILD], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        proc.send_signal(signal.SIGTERM)
        assert "SIGTERM received" in proc.stderr.readline()
        t0 = time.time()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 143 and time.time() - t0 < 10
        assert "second SIGTERM: stopping now" in proc.stderr.read()
    finally:
        proc.kill()
        proc.wait()


def test_several_processes_agree_and_one_process_pays_nothing(monkeypatch):
    def no_gather(x):
        raise AssertionError("a single process gathered")

    assert preemption.agree(0, no_gather) == 0 and preemption.agree(15, no_gather) == 15
    monkeypatch.setattr(jax, "process_count", lambda: 2)
    calls = []

    def gather(x):  # this process saw nothing, the other one SIGTERM
        calls.append(x.tolist())
        return [int(x[0]), signal.SIGTERM]

    assert preemption.agree(0, gather) == signal.SIGTERM and calls == [[0]]


class _FakeRun:
    def __init__(self, error):
        self.error, self.calls, self.run_dir = error, 0, "somewhere"

    def execute(self):
        self.calls += 1
        raise self.error


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_the_commands_exit_with_128_plus_the_signal(signum, code, capsys):
    assert run_command.execute(_FakeRun(Preempted(signum, 1, 3, "DIR"))) == code
    err = capsys.readouterr().err
    assert f"stopped by {signal.Signals(signum).name} after chunk 1 of 3" in err
    assert "rerun the same command to resume" in err
    assert run_command.execute(_FakeRun(runner.RunWriteError("disk full"))) == 4


def test_a_preempted_sweep_stops_before_the_next_agent(monkeypatch, tmp_path, capsys):
    calls = []

    def preempted(self):
        calls.append(self.run_dir.name)
        raise Preempted(signal.SIGTERM, 1, 3, str(self.run_dir))

    monkeypatch.setattr(runner.Run, "execute", preempted)
    code = sweep.main(["--exp", "pendulum_2", "--agents", "hip,vanilla", "--seeds", "2",
                       "--preset", "tiny", "--out", str(tmp_path), "--no-progress"])
    assert code == 143 and calls == ["hip"]
    assert "stopped by SIGTERM" in capsys.readouterr().err
    assert not (tmp_path / "summary.csv").exists()
