"""Discrete latents of DreamerV3 (``AgentConfig.latent="categorical"``): the stochastic state is
``stoch_size`` one-hot vectors of ``latent_classes`` classes each, sampled with straight-through
gradients from a categorical mixed with 1% uniform (Hafner et al. 2023, Sec. 2 and App. B;
DreamerV2, Hafner et al. 2021, Sec. 2 "straight-through gradients").

DreamerV3's reference code: ``dreamerv3/rssm.py`` ``RSSM._logit`` (logits of ``stoch x classes``)
and ``RSSM._dist`` (``outs.OneHot(logits, unimix)`` aggregated over the ``stoch`` axis by a sum);
``embodied/jax/outs.py`` ``Categorical.__init__`` (``probs = (1 - unimix) * softmax(logits) +
unimix / classes``, ``logits = log(probs)``), ``OneHot._onehot_with_grad`` (``sg(onehot) +
(probs - sg(probs))``), ``Categorical.kl`` and ``entropy``; ``configs.yaml``
``rssm: {stoch: 32, classes: 64, unimix: 0.01}`` (the first release, commit ec526b9:
``stoch: 32, classes: 32, unimix: 0.01``, the paper's 32 x 32).

Every array here is flat on its last axis, ``[..., stoch * classes]`` (group-major), as the heads
read ``concat(z, h)``; the functions reshape to ``[..., stoch, classes]`` inside.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class CategoricalState:
    """The HiP-RSSM state with discrete latents: ``logits`` (the unimixed log-probabilities,
    :func:`unimix_logits`), the straight-through one-hot sample ``stoch`` (both ``[..., S * K]``)
    and the GRU state ``deter``."""

    logits: jax.Array
    stoch: jax.Array
    deter: jax.Array

    @property
    def dist(self) -> jax.Array:
        """What the KL reads (:func:`categorical_kl`): the logits."""
        return self.logits


def _groups(x: jax.Array, classes: int) -> jax.Array:
    return x.reshape(x.shape[:-1] + (x.shape[-1] // classes, classes))


def unimix_logits(raw: jax.Array, classes: int, unimix: float) -> jax.Array:
    """``log((1 - unimix) * softmax(raw) + unimix / classes)`` per group, flat ``[..., S * K]``
    (DreamerV3 ``outs.Categorical`` with ``unimix``; 0 gives ``log_softmax(raw)``)."""
    groups = _groups(raw.astype(jnp.float32), classes)
    if unimix:
        probs = (1.0 - unimix) * jax.nn.softmax(groups, -1) + unimix / classes
        out = jnp.log(probs)
    else:
        out = jax.nn.log_softmax(groups, -1)
    return out.reshape(raw.shape)


def probs(logits: jax.Array, classes: int) -> jax.Array:
    """The probabilities ``softmax(logits)`` of every group, flat ``[..., S * K]``."""
    return jax.nn.softmax(_groups(logits, classes), -1).reshape(logits.shape)


def straight_through(onehot: jax.Array, p: jax.Array) -> jax.Array:
    """``sg(onehot) + p - sg(p)``: the value of the sample, the gradient of the probabilities
    (DreamerV3 ``OneHot._onehot_with_grad``)."""
    sg = jax.lax.stop_gradient
    return sg(onehot) + (p - sg(p))


def sample(key: jax.Array, logits: jax.Array, classes: int) -> jax.Array:
    """One one-hot sample per group with straight-through gradients, flat ``[..., S * K]``."""
    groups = _groups(logits, classes)
    index = jax.random.categorical(key, jax.lax.stop_gradient(groups), -1)
    onehot = jax.nn.one_hot(index, classes, dtype=jnp.float32)
    return straight_through(onehot, jax.nn.softmax(groups, -1)).reshape(logits.shape)


def categorical_kl(p: jax.Array, q: jax.Array, classes: int) -> jax.Array:
    """``KL(p || q)`` of two products of categoricals given by their logits, summed over the
    groups ``[...]`` (DreamerV3 ``Categorical.kl`` under ``Agg(..., jnp.sum)``)."""
    lp = jax.nn.log_softmax(_groups(p, classes), -1)
    lq = jax.nn.log_softmax(_groups(q, classes), -1)
    return jnp.sum(jnp.exp(lp) * (lp - lq), (-2, -1))


def categorical_entropy(logits: jax.Array, classes: int) -> jax.Array:
    """Entropy of the product of categoricals, summed over the groups ``[...]``."""
    lp = jax.nn.log_softmax(_groups(logits, classes), -1)
    return -jnp.sum(jnp.exp(lp) * lp, (-2, -1))


def zero_state(batch_shape: tuple[int, ...], stoch: int, classes: int,
               deter: int) -> CategoricalState:
    """A sequence's initial state: zero logits, a zero (not one-hot) sample and a zero GRU state,
    as DreamerV3's ``RSSM.initial`` (``stoch`` zeros)."""
    z = jnp.zeros(batch_shape + (stoch * classes,), jnp.float32)
    return CategoricalState(z, z, jnp.zeros(batch_shape + (deter,), jnp.float32))
