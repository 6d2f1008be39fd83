"""The context C of task inference (paper Section 3.1): the N latest transitions (o, a, r, o')
before a step, oldest first, with a mask for the missing ones.

Replay cuts contexts out of its stored episodes (:func:`hip_jax.training.replay.window`), the
acting policy keeps one as a FIFO per environment (:func:`push`), and the set encoder consumes
them (:mod:`hip_jax.model.task_inference`); this module is the type they share.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Context:
    """A set of N transitions per batch element, ordered oldest..newest on axis -2 (-1 for mask).

    Attributes: obs [..., N, O], action [..., N, A], reward [..., N], next_obs [..., N, O],
    mask [..., N] (1.0 for a real transition, 0.0 for a missing one at an episode start).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    mask: jax.Array


def empty(batch: int, size: int, obs_size: int, action_size: int, mask: float = 0.0) -> Context:
    """``batch`` contexts of ``size`` zero transitions (float32), every mask ``mask``."""
    b, n, f = batch, size, jnp.float32
    return Context(jnp.zeros((b, n, obs_size), f), jnp.zeros((b, n, action_size), f),
                   jnp.zeros((b, n), f), jnp.zeros((b, n, obs_size), f),
                   jnp.full((b, n), mask, f))


def push(context: Context, obs: jax.Array, action: jax.Array, reward: jax.Array,
         next_obs: jax.Array) -> Context:
    """The FIFO ``context`` ``[E, N, ...]`` with the transition ``(obs, action, reward,
    next_obs)`` ``[E, ...]`` appended as the newest (the oldest dropped)."""
    shift = lambda buf, x: jnp.concatenate([buf[:, 1:], x[:, None].astype(buf.dtype)], 1)
    c = context
    return Context(shift(c.obs, obs), shift(c.action, action), shift(c.reward, reward),
                   shift(c.next_obs, next_obs), shift(c.mask, jnp.ones_like(c.mask[:, 0])))
