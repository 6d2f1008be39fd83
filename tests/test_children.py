"""``hip_jax.runs.children``: a child started with :func:`popen` gets a SIGTERM when its parent is
SIGKILLed (a plain ``Popen`` child does not: the control that shows the test can fail), and the
study scripts' runs die with the study."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux's")

STUDIES = Path(__file__).resolve().parents[1] / "studies"

# a stand-in run: notes its start, and a SIGTERM (then exits as a run does after checkpointing)
CHILD = ("import os, signal, sys, time\n"
         "path = sys.argv[1]\n"
         "def term(*_):\n"
         "    open(path, 'a').write('term\\n'); sys.exit(0)\n"
         "signal.signal(signal.SIGTERM, term)\n"
         "open(path, 'a').write(f'started {os.getpid()}\\n')\n"
         "time.sleep(120)\n")

PARENT = ("import subprocess, sys, time\n"
          "from hip_jax.runs import children\n"
          "mode, child, path = sys.argv[1:4]\n"
          "start = children.popen if mode == 'tied' else subprocess.Popen\n"
          "proc = start([sys.executable, '-c', child, path])\n"
          "open(path + '.pid', 'w').write(str(proc.pid))\n"
          "time.sleep(120)\n")

# a study: dmc_single_task.run_all with two runs at once, each run the stand-in above
STUDY = ("import importlib.util, sys, time\n"
         "from types import SimpleNamespace\n"
         "script, child, path = sys.argv[1:4]\n"
         "spec = importlib.util.spec_from_file_location('dmc_single_task', script)\n"
         "mod = importlib.util.module_from_spec(spec); spec.loader.exec_module(mod)\n"
         "mod.run_command = lambda out, task, variant, args: [sys.executable, '-c', child, path]\n"
         "mod.run_all(path + '.out', [('a', 'x'), ('b', 'x')], SimpleNamespace(parallel=2))\n")


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def _wait(path: Path, word: str, count: int, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if sum(line.startswith(word) for line in _lines(path)) >= count:
            return True
        time.sleep(0.1)
    return False


def _kill_parent_after_starts(cmd: list[str], path: Path, starts: int) -> list[int]:
    parent = subprocess.Popen(cmd)
    try:
        assert _wait(path, "started", starts, 120), _lines(path)
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    return [int(line.split()[1]) for line in _lines(path) if line.startswith("started")]


def _reap(pids: list[int]) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_a_tied_child_gets_sigterm_when_its_parent_is_sigkilled(tmp_path):
    path = tmp_path / "tied"
    pids = _kill_parent_after_starts([sys.executable, "-c", PARENT, "tied", CHILD, str(path)],
                                     path, 1)
    try:
        assert _wait(path, "term", 1, 30), _lines(path)
        # the tie execs the command: its pid is the one Popen gave
        assert pids == [int((tmp_path / "tied.pid").read_text())]
    finally:
        _reap(pids)


def test_a_plain_child_outlives_its_sigkilled_parent(tmp_path):
    """The control: without the tie the stand-in notices nothing (the bug of NOTES.md)."""
    path = tmp_path / "plain"
    pids = _kill_parent_after_starts([sys.executable, "-c", PARENT, "plain", CHILD, str(path)],
                                     path, 1)
    try:
        assert not _wait(path, "term", 1, 3), _lines(path)
        os.kill(pids[0], 0)  # still alive
    finally:
        _reap(pids)


def test_a_sigkilled_study_stops_its_runs(tmp_path):
    path = tmp_path / "study"
    cmd = [sys.executable, "-c", STUDY, str(STUDIES / "dmc_single_task.py"), CHILD, str(path)]
    pids = _kill_parent_after_starts(cmd, path, 2)
    try:
        assert _wait(path, "term", 2, 30), _lines(path)
    finally:
        _reap(pids)
