"""Episode replay: a ring buffer of whole episodes on the device, and its sequence sampler.

Storage convention (Dreamer v1). An episode of T agent steps is stored as T + 1 rows:

- ``obs[t]``, t = 0..T: the observation after t agent steps (``obs[0]`` from the reset);
- ``action[t]``: the action taken just before ``obs[t]`` (zeros at t = 0);
- ``reward[t]``: the reward received on arriving at ``obs[t]`` (0 at t = 0);
- ``terminal[t]``: 1.0 where ``obs[t]`` is terminal (no bootstrap past it), else 0.0;
- ``task[t]``: the oracle task vector the environment reports together with ``obs[t]``
  (``State.info["task"]`` of the same environment state), i.e. the task in force when the
  agent acts at ``obs[t]``; for a change inside step t it is the new task;
- ``length``: the number of valid rows (T + 1 for a full episode, fewer when it terminated
  early); rows past it are padding and never sampled as valid.

A transition of the context is ``(obs[t - 1], action[t], reward[t], obs[t])`` for t >= 1.
All shapes are fixed, so :func:`insert` and :func:`sample` are jit- and vmap-safe.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from hip_jax.task_inference import Context


@struct.dataclass
class Episodes:
    """A batch of E episodes of ``R = max_length`` rows each (see the module docstring)."""

    obs: jax.Array  # [E, R, O]
    action: jax.Array  # [E, R, A]
    reward: jax.Array  # [E, R]
    terminal: jax.Array  # [E, R]
    task: jax.Array  # [E, R, K]
    length: jax.Array  # [E] int32, valid rows


@struct.dataclass
class Buffer:
    """Ring buffer of ``capacity`` episodes; ``next_index`` is the slot written next and
    ``num_filled`` the number of slots holding an episode."""

    data: Episodes  # leading axis: capacity
    next_index: jax.Array  # int32 scalar
    num_filled: jax.Array  # int32 scalar

    @property
    def capacity(self) -> int:
        return self.data.length.shape[-1]


@struct.dataclass
class Batch:
    """B sequences of L rows and, for each, the N context transitions before its start.

    ``mask[b, l]`` is 1.0 for rows inside the episode. The context is ordered oldest..newest; its
    newest transition is the one that arrives at the sequence's first observation,
    ``(obs[k-1], action[k], reward[k], obs[k])`` for a start at row k: at acting time, too, the
    FIFO holds the transition into the current observation when ``l`` is inferred (the paper's
    C_l = {t = k-N..k-1} in its indexing (o_t, a_t, r_t, o_{t+1})). Missing transitions (before
    the episode start) have ``ctx_mask`` 0 and all-zero values.
    """

    obs: jax.Array  # [B, L, O]
    action: jax.Array  # [B, L, A]
    reward: jax.Array  # [B, L]
    terminal: jax.Array  # [B, L]
    task: jax.Array  # [B, L, K]
    mask: jax.Array  # [B, L]
    ctx_obs: jax.Array  # [B, N, O]
    ctx_action: jax.Array  # [B, N, A]
    ctx_reward: jax.Array  # [B, N]
    ctx_next_obs: jax.Array  # [B, N, O]
    ctx_mask: jax.Array  # [B, N]

    @property
    def context(self) -> Context:
        return Context(self.ctx_obs, self.ctx_action, self.ctx_reward, self.ctx_next_obs,
                       self.ctx_mask)


def _check_positive(**values: int) -> None:
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"replay: {name}={value!r} is invalid: allowed an integer >= 1")


def init(capacity: int, max_length: int, obs_size: int, action_size: int,
         task_size: int) -> Buffer:
    """An empty buffer for ``capacity`` episodes of at most ``max_length`` rows (T + 1)."""
    _check_positive(capacity=capacity, max_length=max_length, obs_size=obs_size,
                    action_size=action_size)
    if isinstance(task_size, bool) or not isinstance(task_size, int) or task_size < 0:
        raise ValueError(f"replay: task_size={task_size!r} is invalid: allowed an integer >= 0")
    c, r = capacity, max_length
    f = jnp.float32
    data = Episodes(
        obs=jnp.zeros((c, r, obs_size), f), action=jnp.zeros((c, r, action_size), f),
        reward=jnp.zeros((c, r), f), terminal=jnp.zeros((c, r), f),
        task=jnp.zeros((c, r, task_size), f), length=jnp.zeros((c,), jnp.int32))
    return Buffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def insert(buffer: Buffer, episodes: Episodes) -> Buffer:
    """Write E episodes into the next E slots, overwriting the oldest (jit-safe)."""
    cap = buffer.capacity
    e = episodes.length.shape[-1]
    if e > cap:
        raise ValueError(f"replay.insert: {e} episodes exceed the capacity {cap}: allowed <= {cap}")
    for name in ("obs", "action", "reward", "terminal", "task"):
        want, got = getattr(buffer.data, name).shape[1:], getattr(episodes, name).shape[1:]
        if want != got:
            raise ValueError(
                f"replay.insert: episodes.{name} has per-episode shape {got}, allowed {want}")
    idx = (buffer.next_index + jnp.arange(e, dtype=jnp.int32)) % cap
    data = jax.tree_util.tree_map(
        lambda buf, new: buf.at[idx].set(new.astype(buf.dtype)), buffer.data, episodes)
    return Buffer(data, (buffer.next_index + e) % cap, jnp.minimum(buffer.num_filled + e, cap))


def sample(buffer: Buffer, key: jax.Array, batch: int, length: int, context: int) -> Batch:
    """B sequences of L rows with uniform random starts, and their contexts of N transitions.

    An episode is drawn uniformly among the filled slots, then a start row k uniformly among
    those whose window of L rows fits the episode, ``k in [0, max(length_e - L, 0)]``
    (Dreamer v1's sampler; the paper's "clipped to not exceed the episode length minus the
    sequence length"). Windows never cross into another episode; an episode shorter than L gives
    a window from row 0 with ``mask`` 0 past its end. Rows outside the episode are zeros.
    Sampling an empty buffer returns all-masked zeros.
    """
    _check_positive(batch=batch, length=length, context=context)
    d = buffer.data
    rows = d.obs.shape[1]
    if length > rows:
        raise ValueError(f"replay.sample: length={length} exceeds the stored rows {rows}: "
                         f"allowed <= {rows}")
    ep_key, start_key = jax.random.split(key)
    ep = jax.random.randint(ep_key, (batch,), 0, jnp.maximum(buffer.num_filled, 1))
    ep_len = jnp.where(buffer.num_filled > 0, d.length[ep], 0)
    start = jax.random.randint(start_key, (batch,), 0, jnp.maximum(ep_len - length, 0) + 1)

    def gather(field, t, valid):
        x = field[ep[:, None], jnp.clip(t, 0, rows - 1)]
        v = valid.reshape(valid.shape + (1,) * (x.ndim - 2))
        return jnp.where(v, x, 0).astype(field.dtype)

    t = start[:, None] + jnp.arange(length)
    valid = t < ep_len[:, None]
    c = start[:, None] + jnp.arange(1 - context, 1)  # rows of the context transitions
    cvalid = (c >= 1) & (c < ep_len[:, None])
    f = jnp.float32
    return Batch(
        obs=gather(d.obs, t, valid), action=gather(d.action, t, valid),
        reward=gather(d.reward, t, valid), terminal=gather(d.terminal, t, valid),
        task=gather(d.task, t, valid), mask=valid.astype(f),
        ctx_obs=gather(d.obs, c - 1, cvalid), ctx_action=gather(d.action, c, cvalid),
        ctx_reward=gather(d.reward, c, cvalid), ctx_next_obs=gather(d.obs, c, cvalid),
        ctx_mask=cvalid.astype(f))
