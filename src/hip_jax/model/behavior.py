"""Behaviour learning in imagination (paper section 3.3; Dreamer v1 section 3).

From every posterior state of a batch (B * L starts) the actor pi(a | s, l) imagines H steps
through the frozen world model with ``l`` fixed. Rewards come from the reward model, values from
the target critic v'(s, l); the lambda-returns V_lambda (Dreamer v1 eq. 6) are computed
backwards. The actor maximises the discount-weighted lambda-returns by analytic gradients through
the dynamics; the critic v(s, l) regresses them (0.5 squared error, same weights); the target
critic follows the critic softly (tau) or by a hard copy every K updates (Appendix B.3). The
discount of each imagined step is the constant ``discount``, or with ``pcont=True`` (Dreamer v1's
option) the continuation model's mean, so that predicted terminations end the returns.
Actor and critic compute in ``cfg.compute_dtype`` (their outputs, and so the returns and the
losses, are float32); ``cfg.unroll`` unrolls the imagination and lambda-return scans.

This module holds the actor and critic networks, the lambda-returns, the target critic and the
return normalisation of DreamerV3 (``AgentConfig.return_norm``); the actor and value losses
built from them (and DreamerV3's regulariser of the critic towards the target critic,
``value_slowreg``) are in :mod:`hip_jax.model.losses`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hip_jax.config import AgentConfig
from hip_jax.model.networks import Actor, ScalarHead, compute_dtype


def lambda_returns(reward: jax.Array, value: jax.Array, discount: jax.Array,
                   bootstrap: jax.Array, lambda_: float, unroll: int = 1) -> jax.Array:
    """TD(lambda) returns, time-major ``[T, ...]`` (Dreamer v1 ``lambda_return``).

    ``R_t = r_t + d_t * ((1 - lambda) * v_{t+1} + lambda * R_{t+1})`` with ``v_T = R_T =
    bootstrap``; ``value[t]`` is v(s_t), ``discount[t]`` the discount from step t to t + 1.
    ``unroll``: the ``lax.scan``'s unroll factor (same result).
    """
    next_value = jnp.concatenate([value[1:], bootstrap[None]], 0)
    inputs = reward + discount * next_value * (1.0 - lambda_)

    def step(agg, x):
        inp, disc = x
        agg = inp + disc * lambda_ * agg
        return agg, agg

    _, returns = jax.lax.scan(step, bootstrap, (inputs, discount), reverse=True, unroll=unroll)
    return returns


def make_actor(cfg: AgentConfig, action_size: int) -> Actor:
    return Actor(action_size, cfg.actor_layers, cfg.units, cfg.actor_init_std,
                 cfg.actor_mean_scale, cfg.actor_min_std, compute_dtype(cfg.compute_dtype),
                 cfg.actor_dist, cfg.norm, cfg.activation)


def make_critic(cfg: AgentConfig) -> ScalarHead:
    """v(s, l): a unit-variance Gaussian (Dreamer v1) or DreamerV3's symexp two-hot
    (``value_dist``), its output layer zero at first with ``head_zero_init``."""
    return ScalarHead(cfg.value_layers, cfg.units, compute_dtype(cfg.compute_dtype), cfg.norm,
                      cfg.activation, cfg.value_dist, cfg.twohot_bins, cfg.head_zero_init)


def update_target(target, online, count: jax.Array, cfg: AgentConfig):
    """Target critic after ``count`` updates (count counts this one).

    ``soft``: ``target <- tau * online + (1 - tau) * target`` every update. ``hard``: copy
    ``online`` when ``count % target_period == 0``, else keep ``target``.
    """
    if cfg.target_update == "soft":
        tau = cfg.target_tau
        return jax.tree_util.tree_map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)
    copy = count % cfg.target_period == 0
    return jax.tree_util.tree_map(lambda t, o: jnp.where(copy, o, t), target, online)


def return_scale(cfg: AgentConfig, norm: dict, returns: jax.Array, share: jax.Array):
    """DreamerV3's return normalisation (``cfg.return_norm="percentile"``): ``(scale, norm)``
    with the EMAs of the 5th and 95th percentiles of the returns of the valid starts updated by
    this batch (decay ``return_norm_decay``; DreamerV3 ``Normalize(impl='perc', rate=0.01,
    debias=False)`` of ``embodied/jax/utils.py``, starting at 0) and ``scale = max(1, hi -
    lo)`` of the updated EMAs (DreamerV3 uses the updated statistics, ``limit=1``). Without it
    ``(1.0, norm)``."""
    if cfg.return_norm == "none":
        return 1.0, norm
    valid = jnp.broadcast_to(share[None] > 0, returns.shape)
    masked = jnp.where(valid, jax.lax.stop_gradient(returns), jnp.nan)
    lo, hi = jnp.nanpercentile(masked, jnp.array([5.0, 95.0]))
    any_valid = jnp.any(valid)
    d = cfg.return_norm_decay
    new = dict(lo=jnp.where(any_valid, d * norm["lo"] + (1.0 - d) * lo, norm["lo"]),
               hi=jnp.where(any_valid, d * norm["hi"] + (1.0 - d) * hi, norm["hi"]))
    return jnp.maximum(1.0, new["hi"] - new["lo"]), new


def init_norm(cfg: AgentConfig) -> dict:
    """The return-normalisation state of a fresh agent (``AgentState.norm``)."""
    if cfg.return_norm == "none":
        return {}
    return dict(lo=jnp.zeros((), jnp.float32), hi=jnp.zeros((), jnp.float32))
