"""Stopping a run cleanly on SIGTERM or SIGINT, at a chunk boundary, so that it can be resumed.

Described in full in ``docs/runs.md`` ("Preemption").
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import sys
import threading
from collections.abc import Callable, Iterator

SIGNALS = (signal.SIGTERM, signal.SIGINT)


def exit_code(signum: int) -> int:
    """``128 + signum``: what a shell reports for a process ended by that signal."""
    return 128 + int(signum)


class Preempted(Exception):
    """The run stopped at a chunk boundary on a signal, with a checkpoint of that boundary."""

    def __init__(self, signum: int, chunk: int, chunks: int, run_dir: str = ""):
        self.signum, self.chunk, self.chunks, self.run_dir = int(signum), chunk, chunks, run_dir
        name = signal.Signals(self.signum).name
        where = f" in {run_dir}" if run_dir else ""
        super().__init__(f"stopped by {name} after chunk {chunk} of {chunks}, checkpoint saved"
                         f"{where}: rerun the same command to resume")

    @property
    def exit_code(self) -> int:
        return exit_code(self.signum)


class StopRequest:
    """Whether (and by which signal) this process was asked to stop."""

    def __init__(self) -> None:
        self.signum: int | None = None

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def request(self, signum: int) -> None:
        if self.signum is None:
            self.signum = int(signum)


_ACTIVE: StopRequest | None = None  # the request of the installed handlers, if any


def first_message(signum: int) -> str:
    return (f"hip_jax: {signal.Signals(signum).name} received: stopping after the current chunk "
            "with a checkpoint (send it again to stop at once, losing the chunk)")


def _nothing(signum, frame) -> None:
    """The Python-level handler: the watcher thread does the work (see the module docstring)."""


def _watch(reader: socket.socket, stop: StopRequest, signals: tuple[int, ...]) -> None:
    """Read signal numbers from the wakeup pipe until it is closed: the first of ``signals``
    requests the stop, the second ends the process."""
    while True:
        try:
            data = reader.recv(64)
        except OSError:
            return
        if not data:
            return
        for signum in data:
            if signum not in signals:
                continue
            if not stop.requested:
                stop.request(signum)
                print(first_message(signum), file=sys.stderr, flush=True)
            else:
                print(f"hip_jax: second {signal.Signals(signum).name}: stopping now",
                      file=sys.stderr, flush=True)
                os._exit(exit_code(signum))


@contextlib.contextmanager
def catch_signals(signals: tuple[int, ...] = SIGNALS) -> Iterator[StopRequest]:
    """Within the block, the first of ``signals`` sets the yielded request (and prints one line
    on stderr) instead of ending the process; a second one ends it at once."""
    global _ACTIVE
    if _ACTIVE is not None:  # nested: the outer block's handlers serve
        yield _ACTIVE
        return
    stop = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield stop  # signal.signal works in the main thread only: never requested here
        return
    reader, writer = socket.socketpair()
    writer.setblocking(False)
    previous = {s: signal.getsignal(s) for s in signals}
    old_fd = signal.set_wakeup_fd(writer.fileno(), warn_on_full_buffer=False)
    for s in signals:
        signal.signal(s, _nothing)
    watcher = threading.Thread(target=_watch, args=(reader, stop, signals), daemon=True,
                               name="hip_jax-signals")
    watcher.start()
    _ACTIVE = stop
    try:
        yield stop
    finally:
        _ACTIVE = None
        for s, old in previous.items():  # None: installed outside Python, cannot be restored
            signal.signal(s, old if old is not None else signal.SIG_DFL)
        signal.set_wakeup_fd(old_fd)
        writer.close()  # the watcher reads the end of the pipe and returns
        watcher.join(timeout=5)
        reader.close()


def agree(signum: int, gather: Callable | None = None) -> int:
    """The signal (0: none) on which the processes stop: this process's ``signum`` alone, or
    with several processes the largest of theirs, through ``gather`` (an allgather of a host
    array, :func:`hip_jax.runs.multihost.to_host`), so that all stop at the same chunk. A
    single process never calls ``gather``: it pays nothing."""
    import jax

    if gather is None or jax.process_count() == 1:
        return int(signum)
    import numpy as np

    return int(np.max(np.asarray(gather(np.asarray([int(signum)], np.int32)))))
