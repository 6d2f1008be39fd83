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

import ctypes
import os
import signal
import subprocess
import sys

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _prctl():
    """libc's ``prctl``, looked up in the parent: the child between fork and exec should call
    it, not load it (the parent may have threads, holding locks a lookup could need)."""
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


def popen(cmd, *, signum: int = signal.SIGTERM, **kwargs) -> subprocess.Popen:
    """``subprocess.Popen(cmd, **kwargs)`` whose child receives ``signum`` when the calling
    process dies (Linux; elsewhere a plain ``Popen``)."""
    prctl = _prctl() if sys.platform.startswith("linux") else None
    if prctl is not None:
        parent = os.getpid()

        def tie() -> None:  # in the child, between fork and exec
            # the parent died before the tie: do not start (a signal sent now would meet the
            # parent's inherited handler, not the run's)
            if prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0) == 0 and os.getppid() != parent:
                os._exit(128 + int(signum))

        kwargs["preexec_fn"] = tie
    return subprocess.Popen(cmd, **kwargs)
