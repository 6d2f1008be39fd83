"""Extending a run to a larger budget: ``python -m hip_jax.run ... train.env_steps=N --extend``.

Described in full in ``docs/runs.md`` ("Extension to a larger budget").
"""

from __future__ import annotations

from typing import Any

import jax

from hip_jax.run_folder import RunFolderError
from hip_jax.runs.checkpoint import CheckpointCorruptError
from hip_jax.training import replay

SET_ASIDE = "shorter-budget"  # the suffix of a checkpoint folder of a partial last chunk
_BUDGET = ("train", "env_steps")


def _differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    keys = sorted(set(old) | set(new))
    out = []
    for k in keys:
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: {a!r} -> {b!r}")
    return out


def differences(old: dict, new: dict, limit: int | None = None) -> list[str]:
    """What differs between two ``config.json`` records, ``"field: old -> new"`` for every config
    field (dotted), the seed count and the first seed; with ``limit``, the first ``limit`` of
    them and ``"N more"`` (another experiment differs in dozens of fields)."""
    diff = _differences(old.get("config", {}), new.get("config", {}))
    for key in ("seeds", "offset"):
        if old.get(key) != new.get(key):
            diff.append(f"{key}: {old.get(key)!r} -> {new.get(key)!r}")
    if limit is not None and len(diff) > limit:
        diff = diff[:limit] + [f"{len(diff) - limit} more"]
    return diff


def check(run_dir, old: dict, new: dict) -> dict:
    """The new ``config.json`` record for an extension of the folder's run ``old`` (its
    ``config.json``) to ``new``, or :class:`RunFolderError` saying why it cannot be one."""
    section, field = _BUDGET
    before = dict(old.get("config", {}))
    before[section] = {k: v for k, v in before.get(section, {}).items() if k != field}
    after = dict(new["config"])
    after[section] = {k: v for k, v in after[section].items() if k != field}
    diff = differences({**old, "config": before}, {**new, "config": after})
    if diff:
        raise RunFolderError(f"run folder {run_dir} cannot be extended: only train.env_steps may "
                             f"change, and {'; '.join(diff)}")
    was, now = old["config"][section][field], new["config"][section][field]
    if now < was:
        raise RunFolderError(f"run folder {run_dir} cannot be extended to train.env_steps={now}: "
                             f"allowed at least its {was}")
    record = dict(new)
    record["extended"] = list(old.get("extended", [])) + ([] if now == was else [was])
    return record


def saved_capacity(manifest: list[dict]) -> int | None:
    """Replay rows per environment of a checkpoint, from its manifest (None if it has none)."""
    for m in manifest:
        if m["path"] == ".buffer.row":
            return int(m["shape"][-1])
    return None


def template_for(template: Any, manifest: list[dict]) -> Any:
    """``template`` (a train-state pytree of ``jax.ShapeDtypeStruct``) with the replay capacity
    of the checkpoint whose manifest this is."""
    have, saved = template.buffer.capacity, saved_capacity(manifest)
    if saved is None or saved == have:
        return template

    def resize(x):
        shape = list(x.shape)
        shape[template.buffer.row.ndim - 1] = saved
        return jax.ShapeDtypeStruct(tuple(shape), x.dtype, sharding=getattr(x, "sharding", None))

    buf = template.buffer
    return template.replace(buffer=buf.replace(
        **{name: resize(getattr(buf, name)) for name in replay.ROW_FIELDS}))


def grow(state: Any, capacity: int) -> Any:
    """A restored train state with the replay grown to ``capacity`` rows per environment."""
    if state.buffer.capacity == capacity:
        return state
    return state.replace(buffer=replay.grow(state.buffer, capacity))


def partial_chunks(ckpt, epochs_per_chunk: int, num_epochs: int) -> list[int]:
    """The complete checkpoints that end a chunk cut short by an earlier, smaller budget: their
    epoch count is below ``step * epochs_per_chunk`` while the new budget has those epochs."""
    out = []
    for step in ckpt.all_steps():
        try:
            meta, _ = ckpt.metadata(step)
        except CheckpointCorruptError:  # restoring it will set it aside as damaged
            continue
        if int(meta.get("epoch", -1)) < min(step * epochs_per_chunk, num_epochs):
            out.append(step)
    return out
