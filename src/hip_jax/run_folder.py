"""The run folder: its layout, and the one reader and writer of its files.

A run folder holds one agent of one experiment with its seeds vmapped in one program::

    RUN_DIR/config.json                 the resolved config (and the seeds, format, JAX version)
    RUN_DIR/seed_<k>/metrics.jsonl      one JSON object per epoch
    RUN_DIR/seed_<k>/tb/                TensorBoard events
    RUN_DIR/checkpoints/<chunk>/        orbax checkpoints of the whole seed-batched TrainState
                                        (metadata: chunk, epoch, evaluation history)
    RUN_DIR/latents.npz                 after the last chunk: the latent trajectories of
                                        ``eval_episodes`` evaluation episodes of every seed
                                        (hip_jax.report.latents.save_latents; drawn by
                                        ``python -m hip_jax.latents RUN_DIR``)
    RUN_DIR/done.json                   written when the last chunk is finished
    RUN_DIR/run.lock                    while a process writes the folder (its pid and host;
                                        hip_jax.runs.run_lock)

:mod:`hip_jax.runs.runner` writes it; the runner (to resume), the reports
(:mod:`hip_jax.report.plots`) and the tests read it, all through this module. Host-side
Python only.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from collections.abc import Iterable
from pathlib import Path


class RunFolderError(ValueError):
    """The run folder cannot be used: it holds another run (a different config, number of seeds
    or format), another process writes it, it cannot be created or written, or none of its
    checkpoints can be read."""


CONFIG = "config.json"
DONE = "done.json"
METRICS = "metrics.jsonl"
CHECKPOINTS = "checkpoints"

# The run folder's format. 2: the step-counted protocol (replay of steps per environment,
# environments and acting states in the checkpoint). Folders without a format are the
# episode-based protocol of earlier versions, whose checkpoints and epochs mean something else.
FORMAT = 2


def seed_dir(run_dir: str | os.PathLike, seed: int) -> Path:
    return Path(run_dir) / f"seed_{seed}"


def metrics_path(run_dir: str | os.PathLike, seed: int) -> Path:
    return seed_dir(run_dir, seed) / METRICS


def read_metrics(path: str | os.PathLike) -> list[dict]:
    """The records of one ``metrics.jsonl`` (``[]`` when it does not exist), skipping a
    half-written last line; a malformed line elsewhere is skipped with a warning."""
    path = Path(path)
    if not path.exists():
        return []
    lines = path.read_text(encoding="utf-8", errors="replace").split("\n")
    records = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            if i != len(lines) - 1:  # not the unterminated last line: a damaged file
                warnings.warn(f"{path}: skipping malformed line {i + 1}", stacklevel=2)
            continue
        if isinstance(record, dict):
            records.append(record)
    return records


def append_metrics(path: str | os.PathLike, records: Iterable[dict]) -> None:
    """Append ``records`` in one write, flushed to the disk before returning (so a checkpoint
    saved afterwards never gets ahead of the metrics it follows). A process killed mid-write
    leaves at most a partial last line, which :func:`read_metrics` skips and
    :func:`truncate_metrics` drops."""
    with open(path, "a") as f:
        f.write("".join(json.dumps(r) + "\n" for r in records))
        f.flush()
        os.fsync(f.fileno())


def write_atomic(path: str | os.PathLike, text: str) -> None:
    """Replace ``path`` by ``text`` at once: a temporary file beside it, flushed to the disk, then
    renamed over it (a process killed meanwhile leaves the old file or the new one, never a
    mixture; at most a stray ``.<name>.<pid>.tmp``)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:  # the rename itself, durable
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def truncate_metrics(path: str | os.PathLike, epochs: int) -> None:
    """Keep the records of the first ``epochs`` epochs (a resumed run recomputes the rest), once
    each, and drop a partial last line; the file is replaced atomically (:func:`write_atomic`)."""
    path = Path(path)
    if path.exists():
        kept, seen = [], set()
        for r in read_metrics(path):
            epoch = r.get("epoch", 0)
            if epoch <= epochs and epoch not in seen:
                seen.add(epoch)
                kept.append(r)
        text = "".join(json.dumps(r) + "\n" for r in kept)
        if text != path.read_text(encoding="utf-8", errors="replace"):
            write_atomic(path, text)


def last_eval(path: str | os.PathLike) -> float:
    """The last ``eval_return`` of a ``metrics.jsonl`` (NaN when there is none)."""
    values = [r["eval_return"] for r in read_metrics(path) if r.get("eval_return") is not None]
    return values[-1] if values else math.nan


def read_json(run_dir: str | os.PathLike, name: str) -> dict | None:
    """``RUN_DIR/<name>`` (:data:`CONFIG` or :data:`DONE`), or None when it does not exist."""
    path = Path(run_dir) / name
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except ValueError as err:  # written by a version whose writes were not atomic
        raise RunFolderError(f"{path} is damaged ({err}): delete it (done.json) or the run "
                             "folder (config.json)") from None


def write_json(run_dir: str | os.PathLike, name: str, record: dict, **kwargs) -> None:
    """Write ``RUN_DIR/<name>`` atomically (:func:`write_atomic`)."""
    write_atomic(Path(run_dir) / name, json.dumps(record, **kwargs))
