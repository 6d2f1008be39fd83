"""Latent task inference: a set encoder and closed-form Bayesian aggregation (paper section 3.1).

The context C_l is a set of N transitions (o, a, r, o'), ordered oldest to newest. Each one is
encoded independently by the set encoder into a latent observation x_n and its variance
sigma_n^2 (Appendix B.3: a shared 240-unit layer, then two separate 240-unit layers, ELU). With
the observation model x_n ~ N(l, diag(sigma_n^2)) and the prior p_0(l) = N(mu_0, diag(sigma_0^2)),
the posterior p(l | C_l) is Gaussian in closed form (Appendix B.1, Volpp et al. 2021)::

    sigma_l^2 = 1 / (1 / sigma_0^2 + sum_n w_n / sigma_n^2)
    mu_l      = mu_0 + sigma_l^2 * sum_n w_n (x_n - mu_0) / sigma_n^2

with weights w_n = mask_n * forgetting ** age_n. ``mask`` removes missing transitions (an
all-masked set gives the prior); ``forgetting`` < 1 fades old evidence (age 0 = the newest
transition), the mechanism the paper proposes for frequent task changes (Appendix C, "breaking
point"); forgetting = 1 and a full mask is the paper's plain aggregation.

With ``compute_dtype="bfloat16"`` the set encoder's dense layers compute in bfloat16; its two
outputs are cast back to float32 before the softplus, so the variances, the precision sums and
the posterior of the aggregation are float32.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from hip_jax.context import Context
from hip_jax.model.networks import dense, hidden, to_float32


def bayesian_aggregation(
    means: jax.Array,
    variances: jax.Array,
    mask: jax.Array | None = None,
    prior_mean: float | jax.Array = 0.0,
    prior_variance: float | jax.Array = 1.0,
    forgetting: float | jax.Array = 1.0,
) -> tuple[jax.Array, jax.Array]:
    """Closed-form Gaussian posterior over l from a set of Gaussian observations (Appendix B.1).

    Args:
      means: x_n, shape ``[..., N, D]`` (set on axis -2, elementwise over the last axis).
      variances: sigma_n^2 > 0, same shape.
      mask: ``[..., N]``, 1 for elements that count, 0 for missing ones (which contribute no
        precision, whatever their values); ``None`` means all count.
      prior_mean, prior_variance: mu_0 and sigma_0^2, broadcastable to ``[..., D]``.
      forgetting: in (0, 1]; the element at position n (of N, newest last) has its precision
        multiplied by ``forgetting ** (N - 1 - n)``.

    Returns:
      ``(mean, variance)`` of p(l | C), each ``[..., D]``.
    """
    if means.shape != variances.shape or means.ndim < 2:
        raise ValueError(
            f"means {means.shape} and variances {variances.shape} must have the same shape "
            "[..., N, D] with N the set axis")
    if mask is not None and mask.shape != means.shape[:-1]:
        raise ValueError(f"mask shape {mask.shape} must be {means.shape[:-1]} (means without D)")
    if isinstance(forgetting, (int, float)) and not 0 < forgetting <= 1:
        raise ValueError(f"forgetting={forgetting!r} is invalid: allowed a number in (0, 1]")
    n = means.shape[-2]
    dtype = means.dtype
    age = jnp.arange(n - 1, -1, -1, dtype=dtype)
    weight = jnp.asarray(forgetting, dtype) ** age
    if mask is not None:
        weight = weight * mask.astype(dtype)
    weight = weight[..., None]
    valid = weight > 0
    precision = jnp.where(valid, weight / jnp.where(valid, variances, 1.0), 0.0)
    residual = jnp.where(valid, means - prior_mean, 0.0)
    post_precision = 1.0 / jnp.asarray(prior_variance, dtype) + jnp.sum(precision, -2)
    variance = 1.0 / post_precision
    mean = prior_mean + variance * jnp.sum(precision * residual, -2)
    return mean, variance


def sample_task(key: jax.Array, mean: jax.Array, variance: jax.Array) -> jax.Array:
    """A reparameterised sample ``l = mu_l + sigma_l * eps`` (gradients flow into mu_l, sigma_l)."""
    return mean + jnp.sqrt(variance) * jax.random.normal(key, mean.shape, mean.dtype)


class SetEncoder(nn.Module):
    """Encodes each transition (o, a, r, o') of a set independently (Appendix B.3).

    A shared ELU layer of ``units``, then two separate ELU layers of ``units``: one followed by a
    linear projection to the latent observation x_n, the other by a projection to its variance
    ``softplus(.) + min_var``. ``dtype``: the layers' compute dtype (``None``: float32); the
    two outputs are float32 in any case. ``norm``, ``act``: each of the three hidden layers is
    dense, ``norm``, ``act`` (:func:`hip_jax.model.networks.hidden`; default ELU, no norm).
    """

    latent_size: int
    units: int = 240
    min_var: float = 1e-4
    dtype: Any = None
    norm: str = "none"
    act: str = "elu"

    @nn.compact
    def __call__(self, context: Context) -> tuple[jax.Array, jax.Array]:
        x = jnp.concatenate(
            [context.obs, context.action, context.reward[..., None], context.next_obs], -1)
        dt = self.dtype
        layer = lambda y, name: hidden(y, self.units, dt, self.norm, self.act, name)
        h = layer(x, "shared")
        m = layer(h, "mean_hidden")
        v = layer(h, "var_hidden")
        mean = to_float32(dense(self.latent_size, dt, name="mean_out")(m), dt)
        raw_var = to_float32(dense(self.latent_size, dt, name="var_out")(v), dt)
        return mean, jax.nn.softplus(raw_var) + self.min_var


class TaskInference(nn.Module):
    """p(l | C): the set encoder followed by Bayesian aggregation, with the padding option.

    ``context_padding="mask"``: missing transitions (mask 0) contribute nothing.
    ``"zeros"`` (the paper): missing transitions are zeros and are encoded like real ones (the
    mask is ignored; the data must hold zeros there, as
    :func:`hip_jax.training.replay.sample` and the acting FIFO provide).
    """

    latent_size: int
    units: int = 240
    min_var: float = 1e-4
    context_padding: str = "mask"
    forgetting: float = 1.0
    prior_mean: float = 0.0
    prior_var: float = 1.0
    dtype: Any = None  # the set encoder's compute dtype; the aggregation is float32
    norm: str = "none"  # the set encoder's hidden layers (SetEncoder)
    act: str = "elu"

    @nn.compact
    def __call__(self, context: Context) -> tuple[jax.Array, jax.Array]:
        if self.context_padding not in ("mask", "zeros"):
            raise ValueError(
                f"context_padding={self.context_padding!r} is invalid: allowed 'mask', 'zeros'")
        means, variances = SetEncoder(self.latent_size, self.units, self.min_var, self.dtype,
                                      self.norm, self.act, name="set_encoder")(context)
        mask = context.mask if self.context_padding == "mask" else None
        return bayesian_aggregation(means, variances, mask, self.prior_mean, self.prior_var,
                                    self.forgetting)
