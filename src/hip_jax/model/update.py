"""The update step of the agent (paper Algorithm 1, lines 5-21), pure over :class:`AgentState`.

:func:`update_step`: one world-model step on the negative ELBO (set encoder included,
:func:`hip_jax.model.losses.world_model_loss`), then one behaviour step from the B * L
posterior states of that batch (:func:`behavior_step`), each weighted by the batch's mask so
that no padded row (past the end of a short episode) starts an imagined rollout that counts
(stop-gradient into the world model; imagination uses the world-model parameters the
posteriors came from, as Dreamer v1 does), then the target critic update. Jit- and vmap-able
(``jax.vmap`` over seeds).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import optax

from hip_jax.model import behavior, losses
from hip_jax.model.agent import Agent, AgentState
from hip_jax.model.networks import global_norm
from hip_jax.model.rssm import RSSMState

if TYPE_CHECKING:
    from hip_jax.model.data import Batch


def model_step(agent: Agent, state: AgentState, batch: Batch, key: jax.Array):
    """One world-model gradient step: ``(state, (post, task), metrics)``."""
    grad_fn = jax.value_and_grad(lambda p: losses.world_model_loss(agent, p, batch, key),
                                 has_aux=True)
    (_, (post, task, metrics)), grads = grad_fn(state.wm_params)
    updates, wm_opt = agent.wm_opt.update(grads, state.wm_opt, state.wm_params)
    wm_params = optax.apply_updates(state.wm_params, updates)
    metrics = {**metrics, "model_grad_norm": global_norm(grads)}
    return state.replace(wm_params=wm_params, wm_opt=wm_opt), (post, task), metrics


def imag_critic(agent: Agent, state: AgentState):
    """The critic parameters the imagined returns and the REINFORCE baseline use
    (``AgentConfig.imag_critic``): the target critic (DreamerV2 ``_target_critic``), or the
    online one (DreamerV3 ``configs.yaml`` ``imag_loss: {slowtar: False}``, whose slow critic
    only regularises, ``value_slowreg``)."""
    return state.critic_params if agent.cfg.imag_critic == "online" else state.target_params


def behavior_step(agent: Agent, state: AgentState, wm_params, post: RSSMState,
                   task: jax.Array | None, key: jax.Array, mask: jax.Array | None = None):
    """One actor and one critic step imagined from every posterior state, target update.

    ``mask`` ``[B, L]`` (the batch's): imagination starts at padded rows (past an episode's
    end) carry weight 0 in both losses and in the metrics; ``None`` weights all equally.
    """
    flat = lambda x: x.reshape((-1,) + x.shape[2:])
    start = jax.tree_util.tree_map(flat, post)
    task = None if task is None else flat(task)
    start_mask = None if mask is None else flat(mask)
    loss_fn = lambda p: losses.actor_loss(
        p, wm_params, imag_critic(agent, state), start, task, key, cfg=agent.cfg,
        model=agent.model, actor=agent.actor, critic=agent.critic, start_mask=start_mask,
        norm=state.norm)
    (a_loss, aux), a_grads = jax.value_and_grad(loss_fn, has_aux=True)(state.actor_params)
    v_fn = lambda p: losses.value_loss(p, aux, critic=agent.critic, cfg=agent.cfg,
                                       target_params=state.target_params)
    v_loss, v_grads = jax.value_and_grad(v_fn)(state.critic_params)
    a_up, a_opt = agent.actor_opt.update(a_grads, state.actor_opt, state.actor_params)
    v_up, v_opt = agent.critic_opt.update(v_grads, state.critic_opt, state.critic_params)
    actor_params = optax.apply_updates(state.actor_params, a_up)
    critic_params = optax.apply_updates(state.critic_params, v_up)
    count = state.step + 1
    target = behavior.update_target(state.target_params, critic_params, count, agent.cfg)
    metrics = {**aux.metrics, "actor_loss": a_loss, "value_loss": v_loss,
               "actor_grad_norm": global_norm(a_grads),
               "value_grad_norm": global_norm(v_grads)}
    state = state.replace(actor_params=actor_params, critic_params=critic_params,
                          target_params=target, actor_opt=a_opt, critic_opt=v_opt, step=count,
                          norm=aux.norm)
    return state, metrics


def update_step(agent: Agent, state: AgentState, batch: Batch, key: jax.Array):
    """One training update (Algorithm 1, lines 5-21): ``(state, metrics)``."""
    model_key, behavior_key = jax.random.split(key)
    old_wm = state.wm_params
    state, (post, task), m_metrics = model_step(agent, state, batch, model_key)
    post = jax.tree_util.tree_map(jax.lax.stop_gradient, post)
    task = None if task is None else jax.lax.stop_gradient(task)
    state, b_metrics = behavior_step(agent, state, old_wm, post, task, behavior_key,
                                      batch.mask)
    metrics = {k: jnp.asarray(v, jnp.float32) for k, v in {**m_metrics, **b_metrics}.items()}
    return state, metrics


def behavior_diagnostics(agent: Agent, state: AgentState, batch: Batch, key: jax.Array) -> dict:
    """The saturated-pose diagnostics of the actor (NOTES.md, "The saturated-pose trap") on one
    batch, without updating anything: :func:`hip_jax.model.losses.action_gradients` from the batch's
    posterior states (the gradient of the returns with respect to the imagined actions, its
    reward and value parts and their outwardness)."""
    model_key, imag_key = jax.random.split(key)
    _, (post, task, _) = losses.world_model_loss(agent, state.wm_params, batch, model_key)
    flat = lambda x: x.reshape((-1,) + x.shape[2:])
    start = jax.tree_util.tree_map(lambda x: flat(jax.lax.stop_gradient(x)), post)
    task = None if task is None else flat(jax.lax.stop_gradient(task))
    out = losses.action_gradients(
        state.actor_params, state.wm_params, imag_critic(agent, state), start, task, imag_key,
        cfg=agent.cfg, model=agent.model, actor=agent.actor, critic=agent.critic,
        start_mask=flat(batch.mask))
    return {k: jnp.asarray(v, jnp.float32) for k, v in out.items()}
