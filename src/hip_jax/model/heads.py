"""DreamerV3's output transforms: symlog / symexp and two-hot regression (Hafner et al. 2023,
"Mastering Diverse Domains through World Models", Sec. 2 "Robust predictions"), pure functions.

Described in full in ``docs/design.md`` ("DreamerV3's heads").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def symlog(x: jax.Array) -> jax.Array:
    """``sign(x) * log(1 + |x|)`` (DreamerV3 ``nets.symlog``)."""
    return jnp.sign(x) * jnp.log1p(jnp.abs(x))


def symexp(x: jax.Array) -> jax.Array:
    """``sign(x) * (exp(|x|) - 1)``, the inverse of :func:`symlog` (DreamerV3 ``nets.symexp``)."""
    return jnp.sign(x) * jnp.expm1(jnp.abs(x))


def twohot_bins(n: int) -> jax.Array:
    """DreamerV3's ``symexp_twohot`` bins for an odd ``n``: ``half = symexp(linspace(-20, 0,
    (n + 1) // 2))`` then ``concat(half, -half[:-1][::-1])``; float32, ascending, symmetric
    about the middle bin, which is exactly 0 (``embodied/jax/heads.py``)."""
    if not isinstance(n, int) or n < 3 or n % 2 == 0:
        raise ValueError(f"twohot_bins: n={n!r} is invalid: allowed an odd integer >= 3")
    half = symexp(jnp.linspace(-20.0, 0.0, (n - 1) // 2 + 1, dtype=jnp.float32))
    return jnp.concatenate([half, -half[:-1][::-1]], 0)


def twohot_encode(x: jax.Array, bins: jax.Array) -> jax.Array:
    """The two-hot vector ``[..., n]`` of targets ``x [...]`` (DreamerV3 ``outs.TwoHot.loss``).

    The weight is split between the last bin at or below ``x`` and the first bin above it in
    proportion to the distance to the other one, so that ``sum(w * bins) = x`` inside the bins'
    range; a target on a bin, or outside the range, puts all its weight on one bin (the nearest
    end outside the range).
    """
    n = bins.shape[-1]
    x = x.astype(jnp.float32)
    below = jnp.sum((bins <= x[..., None]).astype(jnp.int32), -1) - 1
    above = n - jnp.sum((bins > x[..., None]).astype(jnp.int32), -1)
    below = jnp.clip(below, 0, n - 1)
    above = jnp.clip(above, 0, n - 1)
    equal = below == above
    to_below = jnp.where(equal, 1.0, jnp.abs(bins[below] - x))
    to_above = jnp.where(equal, 1.0, jnp.abs(bins[above] - x))
    total = to_below + to_above
    return (jax.nn.one_hot(below, n) * (to_above / total)[..., None]
            + jax.nn.one_hot(above, n) * (to_below / total)[..., None])


def twohot_mean(logits: jax.Array, bins: jax.Array) -> jax.Array:
    """The expected value ``sum(softmax(logits) * bins)`` ``[...]``, summed symmetrically about
    the middle bin as DreamerV3 does (``outs.TwoHot.pred``), so that uniform probabilities give
    exactly 0 (a zero-initialised head predicts 0)."""
    probs = jax.nn.softmax(logits.astype(jnp.float32), -1)
    m = (bins.shape[-1] - 1) // 2
    p1, p2, p3 = probs[..., :m], probs[..., m:m + 1], probs[..., m + 1:]
    b1, b2, b3 = bins[:m], bins[m:m + 1], bins[m + 1:]
    return (p2 * b2).sum(-1) + ((p1 * b1)[..., ::-1] + p3 * b3).sum(-1)


def twohot_nll(logits: jax.Array, bins: jax.Array, target: jax.Array) -> jax.Array:
    """``-sum(twohot(target) * log_softmax(logits))`` ``[...]``: the cross-entropy of the
    two-hot target (DreamerV3 ``outs.TwoHot.loss``); no gradient reaches ``target``."""
    weights = twohot_encode(jax.lax.stop_gradient(target), bins)
    return -jnp.sum(weights * jax.nn.log_softmax(logits.astype(jnp.float32), -1), -1)


def scalar_outputs(dist: str, bins: int) -> int:
    """The width of a scalar head's output layer: 1 (``"normal"``) or ``bins`` logits."""
    return 1 if dist == "normal" else bins


def scalar_mean(dist: str, out: jax.Array) -> jax.Array:
    """The prediction ``[...]`` of a scalar head's output ``[..., 1]`` or ``[..., bins]``."""
    if dist == "normal":
        return out[..., 0]
    return twohot_mean(out, twohot_bins(out.shape[-1]))


def scalar_nll(dist: str, out: jax.Array, target: jax.Array) -> jax.Array:
    """``-log p(target)`` of a scalar head, up to a constant: the unit-variance Gaussian's
    ``0.5 * (mean - target)^2`` (Dreamer v1) or :func:`twohot_nll`; ``[...]``."""
    if dist == "normal":
        return 0.5 * (out[..., 0] - jax.lax.stop_gradient(target)) ** 2
    return twohot_nll(out, twohot_bins(out.shape[-1]), target)

