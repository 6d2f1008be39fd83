"""What the benchmark scripts share: compiling many programs at once, the commit measured, and
the parsing of MuJoCo solver settings (``ITERS/LS[/noeulerdamp]``).

The scripts run as ``python benchmarks/<name>.py``, so this folder is on ``sys.path``.
"""

from __future__ import annotations

import os
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor


def compile_all(lowered: list, workers: int) -> list[tuple]:
    """``(compiled, seconds)`` for every ``jax.stages.Lowered``, compiled on ``workers`` threads.

    XLA compiles outside the GIL, and on the GPU machine each MJX program takes 30-60 s to
    compile on one core: compiling a whole table at once is what makes it fit a device call.
    """

    def one(low):
        t0 = time.perf_counter()
        fn = low.compile()
        return fn, time.perf_counter() - t0

    with ThreadPoolExecutor(max(1, workers)) as pool:
        return list(pool.map(one, lowered))


def parse_solver_settings(text: str, option: str = "--solver") -> list[tuple[int, int, bool]]:
    """MuJoCo solver settings ``"100/50,4/8/noeulerdamp"`` -> ``[(100, 50, True), (4, 8, False)]``.

    Each is ``ITERS/LS`` (``opt.iterations`` / ``opt.ls_iterations``, ints >= 1) with an optional
    ``/noeulerdamp``: ``(solver_iterations, ls_iterations, eulerdamp)`` of ``hip_jax.envs.make``.
    """
    out = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        fields = part.split("/")
        try:
            if len(fields) not in (2, 3) or (len(fields) == 3 and fields[2] != "noeulerdamp"):
                raise ValueError
            iters, ls = int(fields[0]), int(fields[1])
        except ValueError:
            raise ValueError(f"{option}: {part!r} is not ITERS/LS or ITERS/LS/noeulerdamp"
                             ) from None
        if iters < 1 or ls < 1:
            raise ValueError(f"{option}: {part!r}: ITERS and LS must be >= 1")
        out.append((iters, ls, len(fields) == 2))
    if not out:
        raise ValueError(f"{option}: expected at least one ITERS/LS")
    return out


def solver_label(setting) -> str:
    """``(4, 8, False)`` -> ``"4/8 no eulerdamp"``."""
    iters, ls, eulerdamp = setting
    return f"{iters}/{ls}" + ("" if eulerdamp else " no eulerdamp")


def solver_options(setting) -> dict:
    """The ``hip_jax.envs.make`` keywords of a parsed setting (``None``: the robot's defaults)."""
    if setting is None:
        return {}
    return dict(solver_iterations=setting[0], ls_iterations=setting[1], eulerdamp=setting[2])


def commit() -> str:
    """The short hash of HEAD, with ``+dirty`` if tracked files differ from it."""
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, check=True,
                             capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=here, capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return sha + ("+dirty" if dirty else "")
