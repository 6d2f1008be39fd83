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
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from hip_jax.config import AgentConfig
from hip_jax.model.networks import Actor, ScalarHead, compute_dtype, tanh_normal_sample
from hip_jax.model.rssm import RSSMState, WorldModel, features, imagine

sg = jax.lax.stop_gradient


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
                 cfg.actor_mean_scale, cfg.actor_min_std, compute_dtype(cfg.compute_dtype))


def make_critic(cfg: AgentConfig) -> ScalarHead:
    return ScalarHead(cfg.value_layers, cfg.units, compute_dtype(cfg.compute_dtype))


class ActorAux(NamedTuple):
    """What the critic update needs from the actor's rollout (all without gradient)."""

    feat: jax.Array  # [H - 1, N, F] imagined features the returns belong to
    task: jax.Array | None  # [H - 1, N, T] task input at those steps
    returns: jax.Array  # [H - 1, N]
    weight: jax.Array  # [H - 1, N] cumulative discount times the start's mask, normalised
    metrics: dict


def actor_loss(actor_params, wm_params, target_params, start: RSSMState,
               task: jax.Array | None, key: jax.Array, *, cfg: AgentConfig,
               model: WorldModel, actor: Actor, critic: ScalarHead,
               start_mask: jax.Array | None = None,
               ) -> tuple[jax.Array, ActorAux]:
    """``-mean(cumulative discount * V_lambda)`` over an imagined rollout.

    World-model and target-critic parameters, the start states and ``l`` are stop-gradient: only
    ``actor_params`` receive gradient (the world model, set encoder included, is frozen during
    behaviour learning). ``start`` and ``task`` are flat ``[N, ...]``. ``start_mask`` ``[N]``
    (default all ones): the mean runs over the starts where it is 1 only, so padded rows of
    short episodes neither start a rollout that counts nor enter the critic's loss.
    """
    wm_params, target_params, start = sg(wm_params), sg(target_params), sg(start)
    task = None if task is None else sg(task)

    def policy(feat, tsk, k):
        mean, std = actor.apply(actor_params, feat, tsk)
        return tanh_normal_sample(k, mean, std)

    traj = imagine(model, wm_params, start, task, policy, key, cfg.horizon)
    feat = features(traj.states)  # [H, N, F]
    reward = model.apply(wm_params, feat, traj.tasks, method=WorldModel.reward)
    value = critic.apply(target_params, feat, traj.tasks)
    if cfg.pcont:
        pcont = jax.nn.sigmoid(model.apply(wm_params, feat, traj.tasks,
                                           method=WorldModel.pcont_logits))
    else:
        pcont = jnp.full_like(reward, cfg.discount)
    returns = lambda_returns(reward[:-1], value[:-1], pcont[:-1], value[-1], cfg.lambda_,
                             cfg.unroll)
    weight = jnp.cumprod(jnp.concatenate([jnp.ones_like(pcont[:1]), pcont[:-2]], 0), 0)
    n = returns.shape[1]
    m = jnp.ones((n,), returns.dtype) if start_mask is None else start_mask.astype(returns.dtype)
    # mean over the valid starts and the H - 1 steps: sum(w * m * R) / (H - 1) / sum(m)
    share = m * (n / jnp.maximum(jnp.sum(m), 1.0))  # exactly 1 for all when all are valid
    weight = sg(weight * share[None])
    loss = -jnp.mean(weight * returns)
    tasks = None if traj.tasks is None else sg(traj.tasks[:-1])

    def masked(x):  # mean over steps and valid starts
        x = x.reshape(x.shape[:2] + (-1,)).mean(-1)
        return jnp.mean(x * share[None])

    metrics = dict(
        imag_reward=masked(reward), imag_return=masked(returns),
        imag_action_abs=masked(jnp.abs(traj.actions)), imag_pcont=masked(pcont),
    )
    return loss, ActorAux(sg(feat[:-1]), tasks, sg(returns), weight, metrics)


def value_loss(critic_params, aux: ActorAux, *, critic: ScalarHead) -> jax.Array:
    """``mean(cumulative discount * 0.5 * (v(s, l) - sg(V_lambda))^2)``."""
    value = critic.apply(critic_params, aux.feat, aux.task)
    return jnp.mean(aux.weight * 0.5 * (value - sg(aux.returns)) ** 2)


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
