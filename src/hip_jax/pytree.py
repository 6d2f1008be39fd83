"""Two helpers over pytrees that the environments, the acting policy and the trainer share."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def tree_where(mask: jax.Array, new, old):
    """Leafwise ``where(mask, new, old)`` with ``mask`` over the leading axes of every leaf
    (``[E]`` for leaves ``[E, ...]``): the entries of ``new`` where ``mask`` is true."""
    mask = jnp.asarray(mask)

    def pick(a, b):
        return jnp.where(mask.reshape(mask.shape + (1,) * (jnp.ndim(a) - mask.ndim)), a, b)

    return jax.tree_util.tree_map(pick, new, old)


def all_finite(tree) -> jax.Array:
    """True when no floating-point leaf of ``tree`` holds a NaN or an infinity."""
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)
              if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.array(True)
