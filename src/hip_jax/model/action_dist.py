"""The actor's action distributions (paper section 3.3 uses Dreamer v1's; DreamerV2's and
DreamerV3's are options, ``AgentConfig.actor_dist``).

Described in full in ``docs/design.md`` ("The actor's distributions").
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax.scipy.special import ndtr, ndtri

DISTS = ("tanh_normal", "trunc_normal", "bounded_normal")
LOG_2PI = math.log(2.0 * math.pi)
LOG_2 = math.log(2.0)
TRUNC_MIN_STD, TRUNC_STD_SCALE, TRUNC_CLIP = 0.1, 2.0, 1e-6  # DreamerV2
BOUNDED_MIN_STD, BOUNDED_MAX_STD, BOUNDED_STD_SHIFT = 0.1, 1.0, 2.0  # DreamerV3


def _check(kind: str) -> None:
    if kind not in DISTS:
        raise ValueError(f"action distribution {kind!r} is invalid: allowed one of {DISTS}")


def parameters(kind: str, x: jax.Array, y: jax.Array, init_std: float = 5.0,
               mean_scale: float = 5.0, min_std: float = 1e-4) -> tuple[jax.Array, jax.Array]:
    """``(mean, std)`` of distribution ``kind`` from the actor's raw outputs ``x``, ``y``.

    ``init_std``, ``mean_scale`` and ``min_std`` are the tanh-Normal's (Dreamer v1's
    ``AgentConfig.actor_*``); the other two distributions have their references' fixed
    constants (module docstring).
    """
    _check(kind)
    if kind == "tanh_normal":
        raw_init_std = math.log(math.expm1(init_std))
        mean = mean_scale * jnp.tanh(x / mean_scale)
        return mean, jax.nn.softplus(y + raw_init_std) + min_std
    if kind == "trunc_normal":
        return jnp.tanh(x), TRUNC_STD_SCALE * jax.nn.sigmoid(y / 2.0) + TRUNC_MIN_STD
    lo, hi = BOUNDED_MIN_STD, BOUNDED_MAX_STD
    return jnp.tanh(x), (hi - lo) * jax.nn.sigmoid(y + BOUNDED_STD_SHIFT) + lo


def _trunc_bounds(mean, std):
    return (-1.0 - mean) / std, (1.0 - mean) / std


def sample(kind: str, key: jax.Array, mean: jax.Array, std: jax.Array
           ) -> tuple[jax.Array, jax.Array]:
    """A reparameterised sample ``(action, raw)`` (module docstring)."""
    _check(kind)
    if kind == "trunc_normal":
        # inverse CDF: u ~ U(0, 1), x = mean + std * Phi^-1(Phi(a) + u (Phi(b) - Phi(a)))
        a, b = _trunc_bounds(mean, std)
        u = jax.random.uniform(key, mean.shape, mean.dtype)
        pa, pb = ndtr(a), ndtr(b)
        p = jnp.clip(pa + u * (pb - pa), 1e-30, 1.0 - 1e-7)
        x = mean + std * ndtri(p)
        clipped = jnp.clip(x, -1.0 + TRUNC_CLIP, 1.0 - TRUNC_CLIP)
        x = x - jax.lax.stop_gradient(x) + jax.lax.stop_gradient(clipped)
        return x, x
    raw = mean + std * jax.random.normal(key, mean.shape, mean.dtype)
    if kind == "tanh_normal":
        return jnp.tanh(raw), raw
    return jnp.clip(raw, -1.0, 1.0), raw


def _log_tanh_jacobian(u: jax.Array) -> jax.Array:
    """``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2 u))``, exact for any ``u``."""
    return 2.0 * (LOG_2 - u - jax.nn.softplus(-2.0 * u))


def _normal_log_prob(x, mean, std):
    z = (x - mean) / std
    return -0.5 * z**2 - jnp.log(std) - 0.5 * LOG_2PI


def log_prob(kind: str, raw: jax.Array, mean: jax.Array, std: jax.Array) -> jax.Array:
    """``log pi(action)`` from the sample's ``raw`` value, summed over the last axis."""
    _check(kind)
    lp = _normal_log_prob(raw, mean, std)
    if kind == "tanh_normal":
        lp = lp - _log_tanh_jacobian(raw)
    elif kind == "trunc_normal":
        a, b = _trunc_bounds(mean, std)
        lp = lp - _log_mass(a, b)
    return jnp.sum(lp, -1)


def _log_mass(a, b):
    """``log(Phi(b) - Phi(a))`` for ``a <= 0 <= b`` (always so here: |tanh(x)| < 1)."""
    return jnp.log(jnp.maximum(ndtr(b) - ndtr(a), 1e-30))


def entropy(kind: str, mean: jax.Array, std: jax.Array, raw: jax.Array | None = None
            ) -> jax.Array:
    """Differential entropy of the action, summed over the last axis.

    Gaussian and truncated Gaussian: closed forms. The tanh-Normal has none: the one-sample
    estimate ``H(N(mean, std)) + E[log(1 - tanh(u)^2)]`` at the reparameterised pre-tanh sample
    ``raw`` (Dreamer v2 estimates it from samples too, ``common/dists.py`` ``SampleDist``), so
    its gradient is the pathwise one.
    """
    _check(kind)
    gauss = 0.5 * (1.0 + LOG_2PI) + jnp.log(std)
    if kind == "bounded_normal":
        return jnp.sum(gauss, -1)
    if kind == "tanh_normal":
        if raw is None:
            raise ValueError("entropy of the tanh-Normal needs its pre-tanh sample raw")
        return jnp.sum(gauss + _log_tanh_jacobian(raw), -1)
    a, b = _trunc_bounds(mean, std)
    log_z = _log_mass(a, b)
    phi = lambda t: jnp.exp(-0.5 * t**2 - 0.5 * LOG_2PI)
    z = jnp.exp(log_z)
    return jnp.sum(gauss + log_z + (a * phi(a) - b * phi(b)) / (2.0 * z), -1)


def mode(kind: str, mean: jax.Array) -> jax.Array:
    """The deterministic evaluation action: ``tanh(mean)`` for the tanh-Normal (Dreamer v1
    takes the mode of 100 samples; the tanh of the Normal's mode stands in for it), the mean
    (inside (-1, 1)) for the truncated and the bounded Normal."""
    _check(kind)
    return jnp.tanh(mean) if kind == "tanh_normal" else mean


__all__ = ["DISTS", "entropy", "log_prob", "mode", "parameters", "sample"]
