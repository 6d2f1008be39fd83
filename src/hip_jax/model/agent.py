"""HiP-Dreamer and its baselines: one agent, three task sources (paper Algorithm 1).

Which ``l`` each network sees is decided here, in one place (:meth:`Agent.sequence_task`,
:meth:`Agent.act`):

- ``"inferred"`` (HiP-Dreamer): ``l ~ p(l | C)`` from the set encoder and Bayesian aggregation;
  one reparameterised sample per sequence, used for all L steps of the world model and, without
  gradient, for all H imagination steps of the behaviour learning started there.
- ``"none"`` (vanilla Dreamer): no task input anywhere; the networks have no task rows.
- ``"oracle"``: the environment's true task vector of each step stands where ``l`` stands.

Update (:meth:`Agent.update`): one world-model step on the negative ELBO (set encoder included),
then one behaviour step from the B * L posterior states of that batch, each weighted by the
batch's mask so that no padded row (past the end of a short episode) starts an imagined
rollout that counts (stop-gradient into the world model; imagination uses the world-model
parameters the posteriors came from, as Dreamer v1 does), then the target critic update. Pure,
jit- and vmap-able (``jax.vmap`` over seeds).

Acting, per environment step, for a batch of environments:

1. ``observe_transition(ps, obs, action, reward, next_obs)`` after the env step pushes the newest
   transition into the context FIFO (oldest dropped), then ``reset_policy_state(ps, done)``
   empties state and FIFO of the environments that start a new episode (their first obs is the
   reset obs; no transition crosses the boundary);
2. ``act(state, ps, obs, task, key, mode)``: infer ``p(l | C)`` from the FIFO (sample in
   ``"explore"``, mean in ``"eval"``; the oracle task or nothing for the baselines), filter the RSSM
   with (previous state, previous action, obs, l), take the action from pi(a | s, l) (sample +
   Normal(0, expl_noise) noise clipped to [-1, 1] in ``"explore"``, ``tanh(mean)`` in ``"eval"``),
   remember state and action for the next step.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax
from flax import struct

from hip_jax.config import AgentConfig
from hip_jax.model import behavior
from hip_jax.model.networks import global_norm, make_optimizer, tanh_normal_mode, tanh_normal_sample
from hip_jax.model.rssm import RSSMState, WorldModel, features, model_loss, zero_state
from hip_jax.model.task_inference import Context, sample_task
from hip_jax.training.replay import Batch

MODES = ("explore", "eval")


@struct.dataclass
class AgentState:
    """Everything the agent learns: parameters, target critic, optimiser states, update count."""

    wm_params: dict  # world model, set encoder included
    actor_params: dict
    critic_params: dict
    target_params: dict
    wm_opt: optax.OptState
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    step: jax.Array  # int32, updates done


@struct.dataclass
class PolicyState:
    """Acting state per environment (leading axis E).

    rssm: the last posterior state; prev_action: the last action taken ``[E, A]``; context: the
    FIFO of the N latest transitions, oldest first, with its mask; task: the task input used at the
    last step (``l``, the oracle task, or ``[E, 0]``), kept for analysis.
    """

    rssm: RSSMState
    prev_action: jax.Array
    context: Context
    task: jax.Array


@dataclasses.dataclass(frozen=True)
class Agent:
    """The agent's networks and pure functions, for given observation, action and task sizes."""

    cfg: AgentConfig
    obs_size: int
    action_size: int
    task_size: int = 0

    def __post_init__(self):
        if not isinstance(self.cfg, AgentConfig):
            raise ValueError(f"Agent.cfg={self.cfg!r} is invalid: allowed an AgentConfig")
        for name in ("obs_size", "action_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"Agent.{name}={value!r} is invalid: allowed an integer >= 1")
        t = self.task_size
        if isinstance(t, bool) or not isinstance(t, int) or t < 0:
            raise ValueError(f"Agent.task_size={t!r} is invalid: allowed an integer >= 0")
        if self.cfg.task_source == "oracle" and t < 1:
            raise ValueError(f"Agent.task_size={t!r} is invalid for task_source='oracle': "
                             "allowed an integer >= 1 (the environment's task vector size)")

    # Networks and optimisers (cheap to rebuild; flax modules are frozen dataclasses).
    @property
    def model(self) -> WorldModel:
        return WorldModel(self.cfg, self.obs_size)

    @property
    def actor(self):
        return behavior.make_actor(self.cfg, self.action_size)

    @property
    def critic(self):
        return behavior.make_critic(self.cfg)

    @property
    def task_input_size(self) -> int:
        """Width of the task input of every network (0 for ``none``)."""
        size = self.cfg.task_input_size
        return self.task_size if size is None else size

    def _optimizers(self):
        c = self.cfg
        return (make_optimizer(c.model_lr, c.grad_clip, c.adam_eps),
                make_optimizer(c.actor_lr, c.grad_clip, c.adam_eps),
                make_optimizer(c.value_lr, c.grad_clip, c.adam_eps))

    def _task(self, x: jax.Array) -> jax.Array | None:
        return None if self.cfg.task_source == "none" else x

    # ------------------------------------------------------------------------------------------
    def init(self, key: jax.Array) -> AgentState:
        """Fresh parameters; the target critic starts as a copy of the critic."""
        c = self.cfg
        wm_key, actor_key, critic_key = jax.random.split(key, 3)
        obs = jnp.zeros((1, self.obs_size))
        action = jnp.zeros((1, self.action_size))
        task = self._task(jnp.zeros((1, self.task_input_size)))
        n = c.context_size
        context = Context(jnp.zeros((1, n, self.obs_size)), jnp.zeros((1, n, self.action_size)),
                          jnp.zeros((1, n)), jnp.zeros((1, n, self.obs_size)), jnp.ones((1, n)))
        wm_params = self.model.init(wm_key, obs, action, task, context,
                                    method=WorldModel.init_all)
        feat = jnp.zeros((1, c.stoch_size + c.deter_size))
        actor_params = self.actor.init(actor_key, feat, task)
        critic_params = self.critic.init(critic_key, feat, task)
        wm_opt, actor_opt, critic_opt = self._optimizers()
        return AgentState(
            wm_params, actor_params, critic_params,
            jax.tree_util.tree_map(jnp.copy, critic_params),
            wm_opt.init(wm_params), actor_opt.init(actor_params), critic_opt.init(critic_params),
            jnp.zeros((), jnp.int32))

    def infer_task(self, wm_params, context: Context) -> tuple[jax.Array, jax.Array]:
        """(mean, variance) of p(l | C) for ``[..., N, ...]`` contexts (``inferred`` only)."""
        if self.cfg.task_source != "inferred":
            raise ValueError(f"infer_task needs task_source='inferred', not "
                             f"{self.cfg.task_source!r}")
        return self.model.apply(wm_params, context, method=WorldModel.infer_task)

    def sequence_task(self, wm_params, batch: Batch, key: jax.Array | None
                      ) -> tuple[jax.Array | None, dict]:
        """The task input of every row ``[B, L, T]`` (``None`` for ``none``) and l statistics.

        ``inferred``: one sample of p(l | C) per sequence (its mean when ``key`` is None),
        repeated over the L steps; ``oracle``: ``batch.task``.
        """
        src = self.cfg.task_source
        if src == "none":
            return None, {}
        if src == "oracle":
            return batch.task, {}
        mean, var = self.infer_task(wm_params, batch.context)
        lat = mean if key is None else sample_task(key, mean, var)
        stats = dict(task_mean_abs=jnp.mean(jnp.abs(mean)), task_std=jnp.mean(jnp.sqrt(var)),
                     context_fill=jnp.mean(batch.ctx_mask))
        length = batch.obs.shape[1]
        return jnp.broadcast_to(lat[:, None], (lat.shape[0], length, lat.shape[-1])), stats

    def check_batch(self, batch: Batch) -> None:
        """Raise ``ValueError`` (at trace time) when the batch's sizes do not fit the agent."""
        want = dict(obs=self.obs_size, action=self.action_size, ctx_obs=self.obs_size,
                    ctx_next_obs=self.obs_size, ctx_action=self.action_size)
        if self.cfg.task_source == "oracle":
            want["task"] = self.task_size
        for name, size in want.items():
            shape = getattr(batch, name).shape
            if shape[-1] != size:
                raise ValueError(f"batch.{name} has shape {shape}: allowed a last axis of {size}")

    def world_model_loss(self, wm_params, batch: Batch, key: jax.Array):
        """Negative ELBO of the batch; aux: (posterior states, task input [B, L, T], metrics)."""
        self.check_batch(batch)
        task_key, obs_key = jax.random.split(key)
        task, stats = self.sequence_task(wm_params, batch, task_key)
        loss, aux = model_loss(self.model, wm_params, batch.obs, batch.action, batch.reward,
                               batch.mask, task, obs_key, batch.terminal)
        return loss, (aux.post, task, {**aux.metrics, **stats})

    def evaluate_model(self, wm_params, batch: Batch, key: jax.Array) -> dict:
        """Held-out prediction errors of the filtered posteriors (``l`` = posterior mean)."""
        task, _ = self.sequence_task(wm_params, batch, None)
        _, aux = model_loss(self.model, wm_params, batch.obs, batch.action, batch.reward,
                            batch.mask, task, key, batch.terminal)
        m = aux.metrics
        return dict(reward_mse=m["reward_mse"], obs_loss=m["obs_loss"], kl=m["kl"])

    def model_step(self, state: AgentState, batch: Batch, key: jax.Array):
        """One world-model gradient step: ``(state, (post, task), metrics)``."""
        grad_fn = jax.value_and_grad(self.world_model_loss, has_aux=True)
        (_, (post, task, metrics)), grads = grad_fn(state.wm_params, batch, key)
        opt = self._optimizers()[0]
        updates, wm_opt = opt.update(grads, state.wm_opt, state.wm_params)
        wm_params = optax.apply_updates(state.wm_params, updates)
        metrics = {**metrics, "model_grad_norm": global_norm(grads)}
        return state.replace(wm_params=wm_params, wm_opt=wm_opt), (post, task), metrics

    def behaviour_step(self, state: AgentState, wm_params, post: RSSMState,
                       task: jax.Array | None, key: jax.Array, mask: jax.Array | None = None):
        """One actor and one critic step imagined from every posterior state, target update.

        ``mask`` ``[B, L]`` (the batch's): imagination starts at padded rows (past an episode's
        end) carry weight 0 in both losses and in the metrics; ``None`` weights all equally.
        """
        flat = lambda x: x.reshape((-1,) + x.shape[2:])
        start = jax.tree_util.tree_map(flat, post)
        task = None if task is None else flat(task)
        start_mask = None if mask is None else flat(mask)
        loss_fn = lambda p: behavior.actor_loss(
            p, wm_params, state.target_params, start, task, key, cfg=self.cfg,
            model=self.model, actor=self.actor, critic=self.critic, start_mask=start_mask)
        (a_loss, aux), a_grads = jax.value_and_grad(loss_fn, has_aux=True)(state.actor_params)
        v_fn = lambda p: behavior.value_loss(p, aux, critic=self.critic)
        v_loss, v_grads = jax.value_and_grad(v_fn)(state.critic_params)
        _, actor_opt, critic_opt = self._optimizers()
        a_up, a_opt = actor_opt.update(a_grads, state.actor_opt, state.actor_params)
        v_up, v_opt = critic_opt.update(v_grads, state.critic_opt, state.critic_params)
        actor_params = optax.apply_updates(state.actor_params, a_up)
        critic_params = optax.apply_updates(state.critic_params, v_up)
        count = state.step + 1
        target = behavior.update_target(state.target_params, critic_params, count, self.cfg)
        metrics = {**aux.metrics, "actor_loss": a_loss, "value_loss": v_loss,
                   "actor_grad_norm": global_norm(a_grads),
                   "value_grad_norm": global_norm(v_grads)}
        state = state.replace(actor_params=actor_params, critic_params=critic_params,
                              target_params=target, actor_opt=a_opt, critic_opt=v_opt,
                              step=count)
        return state, metrics

    def update(self, state: AgentState, batch: Batch, key: jax.Array):
        """One training update (Algorithm 1, lines 5-21): ``(state, metrics)``."""
        model_key, behaviour_key = jax.random.split(key)
        old_wm = state.wm_params
        state, (post, task), m_metrics = self.model_step(state, batch, model_key)
        post = jax.tree_util.tree_map(jax.lax.stop_gradient, post)
        task = None if task is None else jax.lax.stop_gradient(task)
        state, b_metrics = self.behaviour_step(state, old_wm, post, task, behaviour_key,
                                               batch.mask)
        metrics = {k: jnp.asarray(v, jnp.float32) for k, v in {**m_metrics, **b_metrics}.items()}
        return state, metrics

    # ------------------------------------------------------------------------------------------
    def init_policy_state(self, num_envs: int) -> PolicyState:
        """Zero RSSM state, zero previous action, empty context FIFO, for ``num_envs`` envs."""
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r} is invalid: allowed an integer >= 1")
        e, n, f = num_envs, self.cfg.context_size, jnp.float32
        context = Context(jnp.zeros((e, n, self.obs_size), f),
                          jnp.zeros((e, n, self.action_size), f), jnp.zeros((e, n), f),
                          jnp.zeros((e, n, self.obs_size), f), jnp.zeros((e, n), f))
        return PolicyState(zero_state((e,), self.cfg), jnp.zeros((e, self.action_size), f),
                           context, jnp.zeros((e, self.task_input_size), f))

    def observe_transition(self, ps: PolicyState, obs: jax.Array, action: jax.Array,
                           reward: jax.Array, next_obs: jax.Array) -> PolicyState:
        """Push the transition ``(obs, action, reward, next_obs)`` ``[E, ...]`` into the FIFO."""
        push = lambda buf, x: jnp.concatenate([buf[:, 1:], x[:, None].astype(buf.dtype)], 1)
        c = ps.context
        context = Context(push(c.obs, obs), push(c.action, action), push(c.reward, reward),
                          push(c.next_obs, next_obs), push(c.mask, jnp.ones_like(c.mask[:, 0])))
        return ps.replace(context=context)

    def reset_policy_state(self, ps: PolicyState, mask: jax.Array) -> PolicyState:
        """Reset the environments where ``mask`` ``[E]`` is true (new episode): zero state and
        previous action, empty FIFO."""
        fresh = self.init_policy_state(ps.prev_action.shape[0])
        mask = jnp.asarray(mask).astype(bool)

        def pick(new, old):
            return jnp.where(mask.reshape(mask.shape + (1,) * (old.ndim - 1)), new, old)

        return jax.tree_util.tree_map(pick, fresh, ps)

    def act(self, state: AgentState, ps: PolicyState, obs: jax.Array, task: jax.Array | None,
            key: jax.Array, mode: str = "explore") -> tuple[PolicyState, jax.Array]:
        """One acting step for ``[E, O]`` observations (see the module docstring for the order).

        ``task``: the environments' oracle task vectors ``[E, K]`` (used only by ``oracle``;
        may be ``None`` otherwise). ``mode`` (static): ``"explore"`` or ``"eval"``.
        """
        ps, action, _ = self.act_with_info(state, ps, obs, task, key, mode)
        return ps, action

    def act_with_info(self, state: AgentState, ps: PolicyState, obs: jax.Array,
                      task: jax.Array | None, key: jax.Array, mode: str = "explore"
                      ) -> tuple[PolicyState, jax.Array, dict]:
        """:meth:`act`, and what it computed on the way (for diagnostics): ``post`` (the
        posterior state at ``obs``), ``task_input`` (what the networks saw: ``l``, the oracle
        task, or ``None``) and, for ``inferred``, ``task_mean`` and ``task_var`` of p(l | C)."""
        if mode not in MODES:
            raise ValueError(f"mode={mode!r} is invalid: allowed one of {MODES}")
        src = self.cfg.task_source
        if src == "oracle" and task is None:
            raise ValueError("act: task=None is invalid for task_source='oracle': "
                             "allowed the environments' task vectors [E, K]")
        task_key, obs_key, act_key, noise_key = jax.random.split(key, 4)
        e = obs.shape[0]
        info = {}
        if src == "inferred":
            mean, var = self.infer_task(state.wm_params, ps.context)
            lat = sample_task(task_key, mean, var) if mode == "explore" else mean
            info.update(task_mean=mean, task_var=var)
        elif src == "oracle":
            lat = jnp.asarray(task, jnp.float32)
        else:
            lat = jnp.zeros((e, 0), jnp.float32)
        tsk = self._task(lat)
        embed = self.model.apply(state.wm_params, obs, method=WorldModel.embed)
        post, _ = self.model.apply(state.wm_params, ps.rssm, ps.prev_action, embed, tsk, obs_key,
                                   method=WorldModel.obs_step)
        mean_a, std_a = self.actor.apply(state.actor_params, features(post), tsk)
        if mode == "explore":
            action = tanh_normal_sample(act_key, mean_a, std_a)
            noise = self.cfg.expl_noise * jax.random.normal(noise_key, action.shape)
            action = jnp.clip(action + noise, -1.0, 1.0)
        else:
            action = tanh_normal_mode(mean_a)
        info.update(post=post, task_input=tsk)
        return ps.replace(rssm=post, prev_action=action, task=lat), action, info

    def predict_reward(self, state: AgentState, post: RSSMState,
                       task: jax.Array | None) -> jax.Array:
        """Mean of the reward model p(r_t | s_t, l) at the posterior ``post`` ``[E, ...]``."""
        reward = self.model.apply(state.wm_params, features(post), task,
                                  method=WorldModel.reward)
        return reward.astype(jnp.float32)

