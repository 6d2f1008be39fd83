"""Checkpoints of the whole (seed-batched) train state, on top of ``orbax.checkpoint``.

Described in full in ``docs/runs.md`` ("Checkpoints").
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Callable, Mapping
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from hip_jax.checks import check_int
from hip_jax.runs import checkpoint_leaves as leaves_io

__all__ = ["CheckpointCorruptError", "Checkpointer", "CorruptCheckpointWarning",
           "NoUsableCheckpointError"]


class CheckpointCorruptError(RuntimeError):
    """A checkpoint step cannot be read whole, or its values do not match their checksums."""


class NoUsableCheckpointError(CheckpointCorruptError):
    """Every checkpoint step on disk is damaged."""


class CorruptCheckpointWarning(UserWarning):
    """A damaged checkpoint step was skipped for an earlier one."""

_STATE, _META = "state", "metadata"


class Checkpointer:
    """Saves and restores the whole train state pytree plus a JSON metadata dict.

    Args:
        directory: folder holding one sub-folder per saved step (created if missing).
        max_to_keep: how many of the most recent complete checkpoints to keep (``None``: all).
        async_save: if True (default) :meth:`save` returns once the arrays are copied off the
            device (and NumPy leaves copied) and the files are written by a background thread; call
            :meth:`wait` before depending on it. Otherwise :meth:`save` blocks until the step is
            finalised. Either way the state may be changed or donated once ``save`` returns.
        read_only: open an existing directory for restoring only (no saving, and temporary folders
            of a writer that may still be running are left alone).
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        max_to_keep: int | None = 3,
        *,
        async_save: bool = True,
        read_only: bool = False,
    ):
        if max_to_keep is not None:
            check_int("max_to_keep", max_to_keep, 1, "an integer >= 1, or None (keep all)")
        self.directory = os.path.abspath(os.fspath(directory))
        if read_only and not os.path.isdir(self.directory):
            raise ValueError(f"directory={self.directory!r} does not exist (read_only=True)")
        self.max_to_keep = max_to_keep
        self.async_save = async_save
        self.read_only = read_only
        options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep,
            create=not read_only,
            cleanup_tmp_directories=not read_only,
            enable_async_checkpointing=async_save,
            read_only=read_only,
        )
        self._manager = ocp.CheckpointManager(
            self.directory, options=options, item_names=(_STATE, _META)
        )

    # ------------------------------------------------------------------ queries
    def all_steps(self) -> list[int]:
        """Steps of the complete (finalised) checkpoints on disk, ascending."""
        return sorted(int(s) for s in ocp.step.checkpoint_steps(self.directory))

    def latest_step(self) -> int | None:
        """The last complete checkpoint's step, ``None`` if there is none.

        A save still running (or cut off by a killed process) is not complete and not reported.
        """
        steps = self.all_steps()
        return steps[-1] if steps else None

    # ------------------------------------------------------------------ save
    def save(self, step: int, state: Any, metadata: Mapping[str, Any] | None = None) -> None:
        """Save ``state`` (any pytree) and ``metadata`` (JSON-serialisable dict) as ``step``.

        Steps must increase. Saving prunes to the last ``max_to_keep`` complete checkpoints.
        """
        if self.read_only:
            raise ValueError(f"save(step={step}) on a read_only Checkpointer of {self.directory!r}")
        step = check_int("step", step, 0)
        self._manager.wait_until_finished()
        last = self.latest_step()
        if last is not None and step <= last:
            raise ValueError(
                f"step={step} is not after the latest saved step {last}; steps increase"
            )
        metadata = {} if metadata is None else metadata
        if not isinstance(metadata, Mapping):
            raise ValueError(f"metadata of type {type(metadata).__name__}; allowed: a dict")
        try:
            user = json.loads(json.dumps(dict(metadata), default=leaves_io.json_default))
        except (TypeError, ValueError) as err:
            raise ValueError(f"metadata is not JSON serialisable: {err}") from None
        leaves = jax.tree_util.tree_leaves(state)
        manifest = leaves_io.manifest(state)
        arrays = {}
        for i, (leaf, m) in enumerate(zip(leaves, manifest, strict=True)):
            if int(np.prod(m["shape"])) > 0:
                arrays[f"leaf_{i:06d}"] = leaves_io.stored(leaf)
                m["crc32"] = leaves_io.crc(arrays[f"leaf_{i:06d}"])
        content = {"user": user, "manifest": manifest}
        args = ocp.args.Composite(
            **{
                _STATE: ocp.args.StandardSave(arrays),
                _META: ocp.args.JsonSave({**content, "crc32": leaves_io.json_crc(content)}),
            }
        )
        if not self._manager.save(step, args=args, force=True):
            raise RuntimeError(f"orbax declined to save step {step} in {self.directory!r}")

    def wait(self) -> None:
        """Block until a running asynchronous save is finalised on disk."""
        self._manager.wait_until_finished()

    def close(self) -> None:
        """Wait for pending saves and release orbax's resources."""
        self._manager.close()

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ restore
    def restore(self, step: int | None = None, like: Any = None) -> tuple[Any, dict]:
        """Restore ``(state, metadata)`` of ``step`` (default: the latest complete one).

        ``like`` is a template pytree with the structure, shapes and dtypes of the saved state:
        concrete leaves or ``jax.ShapeDtypeStruct`` (e.g. from ``jax.eval_shape``). The result has
        the template's structure; each leaf is rebuilt as the template leaf's kind (see module
        docstring). A template that does not match the checkpoint raises ``ValueError``.
        """
        if like is None:
            raise ValueError("restore needs like=<template pytree> (concrete or ShapeDtypeStruct)")
        steps = self.all_steps()
        if step is None:
            if not steps:
                raise FileNotFoundError(f"no complete checkpoint in {self.directory!r}")
            step = steps[-1]
        elif step not in steps:
            raise ValueError(f"step={step!r} has no complete checkpoint; available: {steps}")
        where = os.path.join(self.directory, str(step))
        saved = self._metadata(step)
        leaves, treedef = jax.tree_util.tree_flatten(like)
        leaves_io.check_template(leaves_io.manifest(like), saved["manifest"], step)
        targets = {}
        for i, leaf in enumerate(leaves):
            shape, dtype = leaves_io.spec(leaf)
            if int(np.prod(shape)) == 0:
                continue
            sharding = (
                leaves_io.device_sharding(leaf)
                if isinstance(leaf, (jax.Array, jax.ShapeDtypeStruct))
                else None
            )
            targets[f"leaf_{i:06d}"] = jax.ShapeDtypeStruct(shape, dtype, sharding=sharding)
        arrays = {}
        if targets:
            try:
                arrays = self._manager.restore(
                    step, args=ocp.args.Composite(**{_STATE: ocp.args.StandardRestore(targets)})
                )[_STATE]
            except Exception as err:  # truncated, missing or undecodable array files
                raise CheckpointCorruptError(f"{where}: state unreadable: {_short(err)}") from err
        for i, m in enumerate(saved["manifest"]):
            value = arrays.get(f"leaf_{i:06d}")
            expected = m.get("crc32")  # absent in checkpoints older than the checksums
            if value is not None and expected is not None:
                got = leaves_io.crc(value)
                if got is not None and got != expected:
                    raise CheckpointCorruptError(
                        f"{where}: leaf {m['path']} does not match its checksum (crc32 {got}, "
                        f"saved {expected})")
        out = [leaves_io.rebuild(leaf, arrays.get(f"leaf_{i:06d}"))
               for i, leaf in enumerate(leaves)]
        return jax.tree_util.tree_unflatten(treedef, out), saved["user"]

    def metadata(self, step: int) -> tuple[dict, list[dict]]:
        """``(metadata, manifest)`` of a complete step, without its arrays: the saved dict and
        every leaf's key path, shape and dtype. :class:`CheckpointCorruptError` if unreadable."""
        if step not in self.all_steps():
            raise ValueError(f"step={step!r} has no complete checkpoint; available: "
                             f"{self.all_steps()}")
        saved = self._metadata(step)
        return saved["user"], saved["manifest"]

    def _metadata(self, step: int) -> dict:
        self._manager.reload()
        where = os.path.join(self.directory, str(step))
        try:
            saved = self._manager.restore(
                step, args=ocp.args.Composite(**{_META: ocp.args.JsonRestore()})
            )[_META]
            content = {"user": saved["user"], "manifest": saved["manifest"]}
        except Exception as err:  # a missing or unreadable item or file
            raise CheckpointCorruptError(f"{where}: metadata unreadable: {_short(err)}") from err
        if "crc32" in saved and saved["crc32"] != leaves_io.json_crc(content):
            raise CheckpointCorruptError(f"{where}: metadata does not match its checksum")
        return saved

    def restore_latest_valid(
        self, like: Any, agree: Callable[[bool], bool] | None = None
    ) -> tuple[int, Any, dict, list[int]]:
        """``(step, state, metadata, damaged)``: the latest step that restores whole and matches
        its checksums, and the later steps skipped as damaged (each named in a
        :class:`CorruptCheckpointWarning`). :class:`NoUsableCheckpointError` when none is usable,
        ``FileNotFoundError`` when there is no checkpoint at all.

        ``agree(ok) -> bool``: with several processes, whether every process restored the step
        (each reads its own part of it); the default trusts this process alone. ``like`` may
        also be a function of the step that returns its template.
        """
        steps = self.all_steps()
        if not steps:
            raise FileNotFoundError(f"no complete checkpoint in {self.directory!r}")
        damaged, reasons = [], []
        for step in reversed(steps):
            try:
                state, meta = self.restore(step, like=like(step) if callable(like) else like)
                ok, reason = True, ""
            except CheckpointCorruptError as err:
                ok, reason = False, str(err)
            if agree is not None:
                ok = agree(ok)
                reason = reason or f"{self.directory}/{step}: another process could not read it"
            if ok:
                return step, state, meta, damaged
            warnings.warn(f"damaged checkpoint skipped: {reason}", CorruptCheckpointWarning,
                          stacklevel=2)
            damaged.append(step)
            reasons.append(reason)
        raise NoUsableCheckpointError(
            f"no usable checkpoint in {self.directory}: " + "; ".join(reasons))

    def set_aside(self, step: int, why: str = "corrupt") -> str:
        """Rename the (damaged) folder of ``step`` to ``<step>.<why>`` (``.<why>.<n>`` if
        taken): kept for inspection, no longer a step, so that ``step`` can be saved again."""
        if self.read_only:
            raise ValueError(f"set_aside(step={step}) on a read_only Checkpointer")
        source = os.path.join(self.directory, str(step))
        target, n = f"{source}.{why}", 1
        while os.path.exists(target):
            target, n = f"{source}.{why}.{n}", n + 1
        os.rename(source, target)
        self._manager.reload()
        return target


def _short(err: BaseException, limit: int = 300) -> str:
    text = f"{type(err).__name__}: {err}".replace("\n", " ")
    return text if len(text) <= limit else text[:limit] + "..."
