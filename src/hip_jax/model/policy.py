"""The acting policy of the agent (paper Algorithm 1, lines 23-37), for a batch of environments.

Per environment step:

1. :func:`observe_transition` ``(ps, obs, action, reward, next_obs)`` after the env step pushes
   the newest transition into the context FIFO (oldest dropped), then
   :func:`reset_policy_state` ``(agent, ps, done)`` empties state and FIFO of the environments
   that start a new episode (their first obs is the reset obs; no transition crosses the
   boundary);
2. :func:`act` ``(agent, state, ps, obs, task, key, mode)``: infer ``p(l | C)`` from the FIFO
   (sample in ``"explore"``, mean in ``"eval"``; the oracle task or nothing for the baselines),
   filter the RSSM with (previous state, previous action, obs, l), take the action from
   pi(a | s, l) (sample + Normal(0, expl_noise) noise clipped to [-1, 1] in ``"explore"``,
   ``tanh(mean)`` in ``"eval"``), remember state and action for the next step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from hip_jax import context as ctx
from hip_jax.checks import check_int
from hip_jax.model import action_dist
from hip_jax.model.agent import Agent, AgentState
from hip_jax.model.rssm import RSSMState, WorldModel, features, zero_state
from hip_jax.model.task_inference import sample_task
from hip_jax.pytree import tree_where

MODES = ("explore", "eval")


@struct.dataclass
class PolicyState:
    """Acting state per environment (leading axis E).

    rssm: the last posterior state; prev_action: the last action taken ``[E, A]``; context: the
    FIFO of the N latest transitions, oldest first, with its mask; task: the task input used at the
    last step (``l``, the oracle task, or ``[E, 0]``), kept for analysis.
    """

    rssm: RSSMState
    prev_action: jax.Array
    context: ctx.Context
    task: jax.Array


def init_policy_state(agent: Agent, num_envs: int) -> PolicyState:
    """Zero RSSM state, zero previous action, empty context FIFO, for ``num_envs`` envs."""
    e = check_int("num_envs", num_envs)
    f = jnp.float32
    return PolicyState(zero_state((e,), agent.cfg), jnp.zeros((e, agent.action_size), f),
                       ctx.empty(e, agent.cfg.context_size, agent.obs_size, agent.action_size),
                       jnp.zeros((e, agent.task_width), f))


def observe_transition(ps: PolicyState, obs: jax.Array, action: jax.Array, reward: jax.Array,
                       next_obs: jax.Array) -> PolicyState:
    """Push the transition ``(obs, action, reward, next_obs)`` ``[E, ...]`` into the FIFO."""
    return ps.replace(context=ctx.push(ps.context, obs, action, reward, next_obs))


def reset_policy_state(agent: Agent, ps: PolicyState, mask: jax.Array) -> PolicyState:
    """Reset the environments where ``mask`` ``[E]`` is true (new episode): zero state and
    previous action, empty FIFO."""
    fresh = init_policy_state(agent, ps.prev_action.shape[0])
    return tree_where(jnp.asarray(mask).astype(bool), fresh, ps)


def act(agent: Agent, state: AgentState, ps: PolicyState, obs: jax.Array,
        task: jax.Array | None, key: jax.Array, mode: str = "explore"
        ) -> tuple[PolicyState, jax.Array]:
    """One acting step for ``[E, O]`` observations (see the module docstring for the order).

    ``task``: the environments' oracle task vectors ``[E, K]`` (used only by ``oracle``;
    may be ``None`` otherwise). ``mode`` (static): ``"explore"`` or ``"eval"``.
    """
    ps, action, _ = act_with_info(agent, state, ps, obs, task, key, mode)
    return ps, action


def act_with_info(agent: Agent, state: AgentState, ps: PolicyState, obs: jax.Array,
                  task: jax.Array | None, key: jax.Array, mode: str = "explore"
                  ) -> tuple[PolicyState, jax.Array, dict]:
    """:func:`act`, and what it computed on the way (for diagnostics): ``post`` (the
    posterior state at ``obs``), ``post_action`` (the action that led to it), ``task_input``
    (what the networks saw: ``l``, the oracle task, or ``None``) and, for ``inferred``,
    ``task_mean`` and ``task_var`` of p(l | C)."""
    if mode not in MODES:
        raise ValueError(f"mode={mode!r} is invalid: allowed one of {MODES}")
    src = agent.cfg.task_source
    if src == "oracle" and task is None:
        raise ValueError("act: task=None is invalid for task_source='oracle': "
                         "allowed the environments' task vectors [E, K]")
    task_key, obs_key, act_key, noise_key = jax.random.split(key, 4)
    e = obs.shape[0]
    info = {}
    if src == "inferred":
        mean, var = agent.infer_task(state.wm_params, ps.context)
        lat = sample_task(task_key, mean, var) if mode == "explore" else mean
        info.update(task_mean=mean, task_var=var)
    elif src == "oracle":
        lat = jnp.asarray(task, jnp.float32)
    else:
        lat = jnp.zeros((e, 0), jnp.float32)
    tsk = agent.task_input(lat)
    model = agent.model
    embed = model.apply(state.wm_params, obs, method=WorldModel.embed)
    post, _ = model.apply(state.wm_params, ps.rssm, ps.prev_action, embed, tsk, obs_key,
                          method=WorldModel.obs_step)
    mean_a, std_a = agent.actor.apply(state.actor_params, features(post), tsk)
    kind = agent.cfg.actor_dist
    if mode == "explore":
        action, _ = action_dist.sample(kind, act_key, mean_a, std_a)
        noise = agent.cfg.expl_noise * jax.random.normal(noise_key, action.shape)
        action = jnp.clip(action + noise, -1.0, 1.0)
    else:
        action = action_dist.mode(kind, mean_a)  # in [-1, 1] for every distribution
    info.update(post=post, task_input=tsk, post_action=ps.prev_action)
    return ps.replace(rssm=post, prev_action=action, task=lat), action, info


def predict_reward(agent: Agent, state: AgentState, post: RSSMState,
                   task: jax.Array | None, action: jax.Array | None = None) -> jax.Array:
    """Mean of the reward model p(r_t | s_t, l) at the posterior ``post`` ``[E, ...]``
    (``action``: the action that led to it, read with ``reward_action``)."""
    reward = agent.model.apply(state.wm_params, features(post), task, action,
                               method=WorldModel.reward)
    return reward.astype(jnp.float32)
