"""Batching helpers: keep the physics on one flat batch axis under nested ``vmap``.

Nested ``vmap(seeds)(vmap(envs))`` over MJX has crashed on contact-rich tasks (mujoco_playground
issue #326, mujoco issue #3209), and it also hands XLA a two-level batch it fuses worse. The trainer
is written for one seed and vmapped over seeds, so the environment step would be vmapped twice.
:func:`flat_vmap` wraps a function that is already batched over a leading axis: when it is
vmapped again, the new axis is merged into the existing one (``[S, E, ...] -> [S * E, ...]``), the
function runs once on the flat batch, and the result is split back. The function itself is
always called on exactly one batch axis.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import custom_batching


def flat_vmap(fn):
    """Return ``fn`` (batched over the leading axis of every input) made safe to vmap again.

    Every argument of ``fn`` must be a pytree whose array leaves all share the leading batch axis
    (an environment batch). Under an outer ``vmap``, arguments that are not batched by it are
    broadcast, the outer and inner batch axes are merged, ``fn`` is applied once, and the outputs
    are reshaped back to ``[outer, inner, ...]``.
    """

    @custom_batching.custom_vmap
    def wrapped(*args):
        return fn(*args)

    @wrapped.def_vmap
    def _rule(axis_size, in_batched, *args):
        def prepare(arg, batched):
            def leaf(x, b):
                x = jnp.asarray(x)
                if not b:
                    x = jnp.broadcast_to(x, (axis_size,) + x.shape)
                return x.reshape((axis_size * x.shape[1],) + x.shape[2:])

            return jax.tree_util.tree_map(leaf, arg, batched)

        flat = [prepare(a, b) for a, b in zip(args, in_batched, strict=False)]
        out = wrapped(*flat)
        out = jax.tree_util.tree_map(
            lambda y: y.reshape((axis_size, y.shape[0] // axis_size) + y.shape[1:]), out)
        out_batched = jax.tree_util.tree_map(lambda _: True, out)
        return out, out_batched

    return wrapped
