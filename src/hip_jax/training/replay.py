"""Step replay: one ring buffer of agent steps per environment, with episode boundaries.

Described in full in ``docs/design.md`` ("The replay of steps").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from hip_jax.checks import check_int
from hip_jax.model.data import Batch


@struct.dataclass
class Steps:
    """One row per environment, leading axis E (see the storage convention)."""

    obs: jax.Array  # [E, O]
    action: jax.Array  # [E, A]
    reward: jax.Array  # [E]
    terminal: jax.Array  # [E]
    task: jax.Array  # [E, K]


@struct.dataclass
class Buffer:
    """E ring buffers of ``capacity`` rows each (every array ``[E, C, ...]``; counters ``[E]``).

    ``count``: rows written so far; ``head_pos`` / ``head_episode``: position and episode number
    of the last row written (``head_pos`` -1 before the first). ``start``: the rows that may
    start a window of ``seq_len`` rows (module docstring).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    terminal: jax.Array
    task: jax.Array
    pos: jax.Array  # int32
    episode: jax.Array  # int32
    row: jax.Array  # int32, -1 = empty
    start: jax.Array  # bool
    count: jax.Array  # [E] int32
    head_pos: jax.Array  # [E] int32
    head_episode: jax.Array  # [E] int32
    seq_len: int = struct.field(pytree_node=False)

    @property
    def num_envs(self) -> int:
        return self.row.shape[-2]

    @property
    def capacity(self) -> int:
        return self.row.shape[-1]


def _check_int(low: int, **values: int) -> None:
    for name, value in values.items():
        check_int(f"replay: {name}", value, low)


_DATA = ("obs", "action", "reward", "terminal", "task")
ROW_FIELDS = _DATA + ("pos", "episode", "row", "start")  # the [..., E, C, ...] arrays of a Buffer


def init(num_envs: int, capacity: int, obs_size: int, action_size: int, task_size: int,
         seq_len: int) -> Buffer:
    """Empty ring buffers of ``capacity`` rows for ``num_envs`` environments."""
    _check_int(1, num_envs=num_envs, capacity=capacity, obs_size=obs_size,
               action_size=action_size, seq_len=seq_len)
    _check_int(0, task_size=task_size)
    if capacity < seq_len:
        raise ValueError(f"replay: capacity={capacity} is invalid: allowed >= seq_len "
                         f"({seq_len})")
    e, c, f, i = num_envs, capacity, jnp.float32, jnp.int32
    return Buffer(
        obs=jnp.zeros((e, c, obs_size), f), action=jnp.zeros((e, c, action_size), f),
        reward=jnp.zeros((e, c), f), terminal=jnp.zeros((e, c), f),
        task=jnp.zeros((e, c, task_size), f), pos=jnp.zeros((e, c), i),
        episode=jnp.zeros((e, c), i), row=jnp.full((e, c), -1, i),
        start=jnp.zeros((e, c), bool), count=jnp.zeros((e,), i),
        head_pos=jnp.full((e,), -1, i), head_episode=jnp.full((e,), -1, i), seq_len=seq_len)


def _check_steps(buffer: Buffer, steps: Steps, where: str) -> None:
    for name in _DATA:
        want = getattr(buffer, name).shape[2:]
        got = getattr(steps, name).shape
        if got != (buffer.num_envs,) + want:
            raise ValueError(f"replay.{where}: steps.{name} has shape {got}, allowed "
                             f"{(buffer.num_envs,) + want}")


def _write(buffer: Buffer, steps: Steps, write: jax.Array, pos: jax.Array,
           episode: jax.Array) -> Buffer:
    """Write ``steps`` as the next row of every environment where ``write`` [E] is true."""
    env = jnp.arange(buffer.num_envs)
    phys = buffer.count % buffer.capacity
    updates = {}
    for name in _DATA:
        old = getattr(buffer, name)
        new = getattr(steps, name).astype(old.dtype)
        w = write.reshape(write.shape + (1,) * (new.ndim - 1))
        updates[name] = old.at[env, phys].set(jnp.where(w, new, old[env, phys]))
    for name, value in (("pos", pos), ("episode", episode), ("row", buffer.count)):
        old = getattr(buffer, name)
        updates[name] = old.at[env, phys].set(jnp.where(write, value, old[env, phys]))
    # the overwritten row's window start is gone
    updates["start"] = buffer.start.at[env, phys].set(buffer.start[env, phys] & ~write)
    return buffer.replace(
        **updates, count=buffer.count + write.astype(jnp.int32),
        head_pos=jnp.where(write, pos, buffer.head_pos),
        head_episode=jnp.where(write, episode, buffer.head_episode))


def _mark(buffer: Buffer, row: jax.Array, flag: jax.Array) -> Buffer:
    """Set the start flag of logical row ``row`` [E] where ``flag`` and the row is still there."""
    env = jnp.arange(buffer.num_envs)
    phys = jnp.maximum(row, 0) % buffer.capacity
    present = (row >= 0) & (buffer.row[env, phys] == row)
    set_ = flag & present
    return buffer.replace(start=buffer.start.at[env, phys].set(buffer.start[env, phys] | set_))


def append(buffer: Buffer, steps: Steps, mask: jax.Array | None = None) -> Buffer:
    """Write one agent step ``(obs, action, reward, terminal, task)`` per environment as the
    next row of its current episode (call :func:`begin` first for a fresh buffer); only where
    ``mask`` [E] is true, if given."""
    _check_steps(buffer, steps, "append")
    write = (jnp.ones((buffer.num_envs,), bool) if mask is None
             else jnp.asarray(mask).astype(bool))
    pos = buffer.head_pos + 1
    buffer = _write(buffer, steps, write, pos, buffer.head_episode)
    # the window of L rows ending here now fits its episode
    length = buffer.seq_len
    return _mark(buffer, buffer.count - length, write & (pos >= length - 1))


def begin(buffer: Buffer, first: Steps, mask: jax.Array) -> Buffer:
    """End the current episode of every environment where ``mask`` [E] is true and start a new
    one whose first row (``pos`` 0) is ``first`` (a reset observation; action, reward and
    terminal are stored as given, normally zeros). Other environments are left unchanged.

    An ending episode with at least one transition but fewer than ``seq_len`` rows becomes a
    (masked) window start at its first row.
    """
    _check_steps(buffer, first, "begin")
    mask = jnp.asarray(mask).astype(bool)
    short = mask & (buffer.head_pos >= 1) & (buffer.head_pos + 1 < buffer.seq_len)
    buffer = _mark(buffer, buffer.count - 1 - buffer.head_pos, short)
    buffer = _write(buffer, first, mask, jnp.zeros_like(buffer.head_pos),
                    buffer.head_episode + 1)
    if buffer.seq_len == 1:  # a window of one row fits at once
        buffer = _mark(buffer, buffer.count - 1, mask)
    return buffer


def episodes(first: Steps, steps: Steps) -> Steps:
    """Episodes in the storage convention from a time-major recording: ``first`` ``[E, ...]``
    (the rows of the reset observations) and ``steps`` ``[T, E, ...]`` (the rows of the T agent
    steps that followed) become episode-major ``[E, T + 1, ...]`` rows, the input of
    :func:`from_episodes`."""
    return jax.tree_util.tree_map(
        lambda f, s: jnp.swapaxes(jnp.concatenate([f[None], s], 0), 0, 1), first, steps)


def from_episodes(obs: jax.Array, action: jax.Array, reward: jax.Array, terminal: jax.Array,
                  task: jax.Array, length: jax.Array, seq_len: int) -> Buffer:
    """A buffer holding E recorded episodes, one per environment lane, in the storage
    convention (``obs`` ``[E, T + 1, O]`` etc.; ``length`` [E]: valid rows, T + 1 for a full
    episode; rows past it are ignored). Every episode is ended, so short ones are window
    starts too. For offline data and tests."""
    e, rows = obs.shape[:2]
    buffer = init(e, max(rows + 1, seq_len), obs.shape[-1], action.shape[-1], task.shape[-1],
                  seq_len)
    at = lambda t: Steps(obs[:, t], action[:, t], reward[:, t], terminal[:, t], task[:, t])
    buffer = begin(buffer, at(0), jnp.ones((e,), bool))
    buffer = jax.lax.fori_loop(1, rows, lambda t, b: append(b, at(t), t < length), buffer)
    return begin(buffer, at(0), jnp.ones((e,), bool))  # closes them (a dummy row each)


def num_starts(buffer: Buffer) -> jax.Array:
    """How many window starts the buffer holds (int32 scalar)."""
    return jnp.sum(buffer.start.astype(jnp.int32))


def window(buffer: Buffer, env: jax.Array, start: jax.Array, length: int, context: int,
           valid: jax.Array | None = None) -> Batch:
    """The windows of ``length`` rows starting at physical row ``start`` [B] of environment
    ``env`` [B], with their contexts of ``context`` transitions (see :class:`Batch`).

    ``valid`` [B] (default all): windows marked invalid come back all-masked zeros.
    """
    _check_int(1, length=length, context=context)
    cap = buffer.capacity
    if length > cap:
        raise ValueError(f"replay.window: length={length} exceeds the capacity {cap}: "
                         f"allowed <= {cap}")
    b = env.shape[0]
    valid = jnp.ones((b,), bool) if valid is None else valid
    first_row = buffer.row[env, start]
    ep = buffer.episode[env, start]
    valid = valid & (first_row >= 0)

    def rows_at(offsets):  # logical rows first_row + offsets -> (physical, present in episode)
        logical = first_row[:, None] + offsets
        phys = logical % cap
        ok = (buffer.row[env[:, None], phys] == logical) & (
            buffer.episode[env[:, None], phys] == ep[:, None]) & valid[:, None]
        return phys, ok

    def gather(field, phys, ok):
        x = field[env[:, None], phys]
        v = ok.reshape(ok.shape + (1,) * (x.ndim - 2))
        return jnp.where(v, x, 0).astype(field.dtype)

    t, ok = rows_at(jnp.arange(length))
    c, cok = rows_at(jnp.arange(1 - context, 1))  # rows the context transitions arrive at
    p, pok = rows_at(jnp.arange(-context, 0))  # their predecessors
    cok = cok & pok & (buffer.pos[env[:, None], c] >= 1)
    f = jnp.float32
    return Batch(
        obs=gather(buffer.obs, t, ok), action=gather(buffer.action, t, ok),
        reward=gather(buffer.reward, t, ok), terminal=gather(buffer.terminal, t, ok),
        task=gather(buffer.task, t, ok), mask=ok.astype(f),
        ctx_obs=gather(buffer.obs, p, cok), ctx_action=gather(buffer.action, c, cok),
        ctx_reward=gather(buffer.reward, c, cok), ctx_next_obs=gather(buffer.obs, c, cok),
        ctx_mask=cok.astype(f))


def sample(buffer: Buffer, key: jax.Array, batch: int, length: int, context: int) -> Batch:
    """B windows drawn uniformly over every window start of every environment, with contexts.

    ``length`` must be the buffer's ``seq_len`` (the start flags are kept for it). A buffer
    without any start gives all-masked zeros.
    """
    _check_int(1, batch=batch, length=length, context=context)
    if length != buffer.seq_len:
        raise ValueError(f"replay.sample: length={length} is invalid: allowed the buffer's "
                         f"seq_len ({buffer.seq_len})")
    flags = buffer.start.reshape(-1).astype(jnp.int32)
    cum = jnp.cumsum(flags)
    total = cum[-1]
    draw = jax.random.randint(key, (batch,), 0, jnp.maximum(total, 1))
    idx = jnp.clip(jnp.searchsorted(cum, draw, side="right"), 0, flags.shape[0] - 1)
    env, start = idx // buffer.capacity, idx % buffer.capacity
    return window(buffer, env, start, length, context, valid=jnp.broadcast_to(total > 0, (batch,)))


def grow(buffer: Buffer, capacity: int) -> Buffer:
    """The same buffer with ``capacity`` rows per environment (not fewer than it has), for a run
    extended to a larger budget (:mod:`hip_jax.runs.extension`). The new rows are empty, as
    :func:`init` makes them, after the old ones. Any leading batch axes (seeds) are kept.

    Only a buffer that never wrapped can grow: its rows then keep their positions, so every
    window start, every context and every :func:`sample` draw (uniform over the start flags,
    environment by environment) is the same as in a buffer that had the larger capacity from the
    start. Host-side (not under ``jit``); the check that it never wrapped needs the counters on
    this process (a buffer spread over several processes is taken as given).
    """
    old = buffer.capacity
    check_int("replay.grow: capacity", capacity, old, f"an integer >= the buffer's {old}")
    if capacity == old:
        return buffer
    if getattr(buffer.count, "is_fully_addressable", True):
        written = int(jnp.max(buffer.count))
        if written > old:
            raise ValueError(f"replay.grow: the buffer wrapped ({written} rows written into "
                             f"{old}); its rows cannot keep their positions")
    axis = buffer.row.ndim - 1  # [..., E, C]: the capacity axis of every per-row array

    def pad(x, value):
        widths = [(0, 0)] * x.ndim
        widths[axis] = (0, capacity - old)
        return jnp.pad(x, widths, constant_values=value)

    return buffer.replace(**{name: pad(getattr(buffer, name), -1 if name == "row" else 0)
                             for name in ROW_FIELDS})  # init's values: row -1, the rest 0
