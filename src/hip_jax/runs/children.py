"""Runs started by a study script die with it.

A study (``studies/*.py``) starts each run as a child process (``python -m hip_jax.run``) and
passes a SIGTERM on, so each run ends its chunk, checkpoints (:mod:`hip_jax.runs.preemption`)
and stops. A SIGKILL of the study (``timeout -k``, the out-of-memory killer, a job scheduler's
hard stop) reaches none of its children: they would run on, holding the cores, the GPU and
their run folders' locks, and a study started again would find its runs still busy. On Linux,
:func:`popen` asks the kernel to send each child a SIGTERM when the study dies, however it
dies (``prctl(PR_SET_PDEATHSIG)``, which an ``exec`` keeps); a run then stops as after any
SIGTERM, its last chunk checkpointed. Elsewhere the children are started as before.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>

# The child's first program: ties itself to the parent, then becomes the command (``exec``
# keeps the tie, the pid, the environment and the folder). Done in a program of its own rather
# than in ``preexec_fn``, which would make ``subprocess`` fork the parent (jax's threads
# included: jax warns of a deadlock) instead of spawning the child. ``-I -S``: the least of a
# start (no site packages, no PYTHON* variables; the command still gets the environment).
TIE = ("import ctypes, os, sys\n"
       "parent, signum = int(sys.argv[1]), int(sys.argv[2])\n"
       "try:\n"
       "    prctl = ctypes.CDLL(None, use_errno=True).prctl\n"
       f"    tied = prctl({PR_SET_PDEATHSIG}, signum, 0, 0, 0) == 0\n"
       "except (OSError, AttributeError):\n"
       "    tied = False\n"
       "if tied and os.getppid() != parent:  # the parent died before the tie: do not start\n"
       "    sys.exit(128 + signum)\n"
       "os.execvp(sys.argv[3], sys.argv[3:])\n")


def popen(cmd, *, signum: int = signal.SIGTERM, **kwargs) -> subprocess.Popen:
    """``subprocess.Popen(cmd, **kwargs)`` whose child receives ``signum`` when the calling
    process dies (Linux; elsewhere a plain ``Popen``). The child's pid is the command's."""
    if sys.platform.startswith("linux"):
        cmd = [sys.executable, "-I", "-S", "-c", TIE, str(os.getpid()), str(int(signum)), *cmd]
    return subprocess.Popen(cmd, **kwargs)
