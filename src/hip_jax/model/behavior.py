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

This module holds the actor and critic networks, the lambda-returns and the target critic; the
actor and value losses built from them are in :mod:`hip_jax.model.losses`.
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
                 cfg.actor_dist)


def make_critic(cfg: AgentConfig) -> ScalarHead:
    return ScalarHead(cfg.value_layers, cfg.units, compute_dtype(cfg.compute_dtype))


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
