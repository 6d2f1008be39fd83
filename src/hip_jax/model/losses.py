"""The losses of the agent, as pure functions (paper Eq. 1 and Section 3.3; Dreamer v1 Eq. 6-8).

- :func:`world_model_loss`: the negative ELBO of a replay batch (observation and reward
  reconstruction, KL-balanced posterior-prior KL with free nats; :func:`hip_jax.model.rssm.
  model_loss`), with the task input of each sequence chosen by :meth:`Agent.sequence_task`, so
  the set encoder of HiP-Dreamer is trained through it;
- :func:`actor_loss`: ``-mean(cumulative discount * V_lambda)`` of rollouts imagined from the
  posterior states with ``l`` fixed (analytic gradients through the frozen world model);
- :func:`value_loss`: the critic's 0.5 squared error to the same lambda-returns, same weights;
- :func:`evaluate_model`: held-out prediction errors of the world model (no gradient).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from hip_jax.config import AgentConfig
from hip_jax.model.behavior import lambda_returns
from hip_jax.model.networks import Actor, ScalarHead, tanh_normal_sample
from hip_jax.model.rssm import RSSMState, WorldModel, features, imagine, model_loss

if TYPE_CHECKING:
    from hip_jax.model.agent import Agent
    from hip_jax.training.replay import Batch

sg = jax.lax.stop_gradient


def world_model_loss(agent: Agent, wm_params, batch: Batch, key: jax.Array):
    """Negative ELBO of the batch; aux: (posterior states, task input [B, L, T], metrics)."""
    agent.check_batch(batch)
    task_key, obs_key = jax.random.split(key)
    task, stats = agent.sequence_task(wm_params, batch, task_key)
    loss, aux = model_loss(agent.model, wm_params, batch.obs, batch.action, batch.reward,
                           batch.mask, task, obs_key, batch.terminal)
    return loss, (aux.post, task, {**aux.metrics, **stats})


def evaluate_model(agent: Agent, wm_params, batch: Batch, key: jax.Array) -> dict:
    """Held-out prediction errors of the filtered posteriors (``l`` = posterior mean)."""
    task, _ = agent.sequence_task(wm_params, batch, None)
    _, aux = model_loss(agent.model, wm_params, batch.obs, batch.action, batch.reward,
                        batch.mask, task, key, batch.terminal)
    m = aux.metrics
    return dict(reward_mse=m["reward_mse"], obs_loss=m["obs_loss"], kl=m["kl"])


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
