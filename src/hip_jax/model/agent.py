"""HiP-Dreamer and its baselines: one agent, three task sources (paper Algorithm 1).

:class:`Agent` holds the networks and optimisers of given observation, action and task sizes
(built once) and decides, in one place, which ``l`` each network sees
(:meth:`Agent.sequence_task`; at acting time :func:`hip_jax.model.policy.act`):

- ``"inferred"`` (HiP-Dreamer): ``l ~ p(l | C)`` from the set encoder and Bayesian aggregation;
  one reparameterised sample per sequence, used for all L steps of the world model and, without
  gradient, for all H imagination steps of the behaviour learning started there.
- ``"none"`` (vanilla Dreamer): no task input anywhere; the networks have no task rows.
- ``"oracle"``: the environment's true task vector of each step stands where ``l`` stands.

The rest of the agent is split as Brax splits its agents, each piece a module of pure functions
that take the :class:`Agent` first:

- :mod:`hip_jax.model.losses`: the world-model, actor and value losses;
- :mod:`hip_jax.model.update`: the update step (world model, then behaviour, then target);
- :mod:`hip_jax.model.policy`: the acting policy (context FIFO, RSSM filter, actor).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import optax
from flax import struct

from hip_jax import context as ctx
from hip_jax.checks import check_int
from hip_jax.config import AgentConfig
from hip_jax.model import behavior
from hip_jax.model.networks import make_optimizer
from hip_jax.model.rssm import WorldModel, feature_size
from hip_jax.model.task_inference import sample_task

if TYPE_CHECKING:  # the model reads replay's batches; replay knows nothing of the model
    from hip_jax.model.data import Batch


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
    # the actor's return normalisation (AgentConfig.return_norm: EMAs "lo", "hi"; {} without)
    norm: dict = struct.field(default_factory=dict)


_BUILT = dict(init=False, repr=False, compare=False)


@dataclasses.dataclass(frozen=True)
class Agent:
    """The agent's networks and optimisers, for given observation, action and task sizes.

    ``task_size``: the environment's task vector size (the oracle's input). Built once on
    construction: ``model`` (the world model, set encoder included), ``actor``, ``critic`` and
    the optax transformations ``wm_opt``, ``actor_opt``, ``critic_opt``.
    """

    cfg: AgentConfig
    obs_size: int
    action_size: int
    task_size: int = 0
    model: WorldModel = dataclasses.field(**_BUILT)
    actor: behavior.Actor = dataclasses.field(**_BUILT)
    critic: behavior.ScalarHead = dataclasses.field(**_BUILT)
    wm_opt: optax.GradientTransformation = dataclasses.field(**_BUILT)
    actor_opt: optax.GradientTransformation = dataclasses.field(**_BUILT)
    critic_opt: optax.GradientTransformation = dataclasses.field(**_BUILT)

    def __post_init__(self):
        if not isinstance(self.cfg, AgentConfig):
            raise ValueError(f"Agent.cfg={self.cfg!r} is invalid: allowed an AgentConfig")
        check_int("Agent.obs_size", self.obs_size)
        check_int("Agent.action_size", self.action_size)
        check_int("Agent.task_size", self.task_size, 0)
        if self.cfg.task_source == "oracle" and self.task_size < 1:
            raise ValueError(f"Agent.task_size={self.task_size!r} is invalid for "
                             "task_source='oracle': allowed an integer >= 1 (the environment's "
                             "task vector size)")
        c = self.cfg
        built = dict(model=WorldModel(c, self.obs_size),
                     actor=behavior.make_actor(c, self.action_size),
                     critic=behavior.make_critic(c),
                     wm_opt=make_optimizer(c.model_lr, c.grad_clip, c.adam_eps),
                     actor_opt=make_optimizer(c.actor_lr, c.grad_clip, c.adam_eps),
                     critic_opt=make_optimizer(c.value_lr, c.grad_clip, c.adam_eps))
        for name, value in built.items():
            object.__setattr__(self, name, value)

    @property
    def task_width(self) -> int:
        """Width of the task input of every network: ``latent_task_size`` (inferred), the
        environment's ``task_size`` (oracle) or 0 (none)."""
        return {"inferred": self.cfg.latent_task_size, "none": 0,
                "oracle": self.task_size}[self.cfg.task_source]

    def task_input(self, x: jax.Array) -> jax.Array | None:
        """What the networks get for the task input ``x``: ``x``, or None for vanilla."""
        return None if self.cfg.task_source == "none" else x

    def init(self, key: jax.Array) -> AgentState:
        """Fresh parameters; the target critic starts as a copy of the critic."""
        c = self.cfg
        wm_key, actor_key, critic_key = jax.random.split(key, 3)
        obs = jnp.zeros((1, self.obs_size))
        action = jnp.zeros((1, self.action_size))
        task = self.task_input(jnp.zeros((1, self.task_width)))
        context = ctx.empty(1, c.context_size, self.obs_size, self.action_size, mask=1.0)
        wm_params = self.model.init(wm_key, obs, action, task, context,
                                    method=WorldModel.init_all)
        feat = jnp.zeros((1, feature_size(c)))
        actor_params = self.actor.init(actor_key, feat, task)
        critic_params = self.critic.init(critic_key, feat, task)
        return AgentState(
            wm_params, actor_params, critic_params,
            jax.tree_util.tree_map(jnp.copy, critic_params),
            self.wm_opt.init(wm_params), self.actor_opt.init(actor_params),
            self.critic_opt.init(critic_params), jnp.zeros((), jnp.int32),
            behavior.init_norm(c))

    def infer_task(self, wm_params, context: ctx.Context) -> tuple[jax.Array, jax.Array]:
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
