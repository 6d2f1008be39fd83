"""The end-to-end jitted trainer: Algorithm 1 of the paper (Appendix B.2), on the accelerator.

``make_train(config)`` returns a pure ``train(key) -> (TrainState, metrics)`` that can be jitted and
vmapped over seeds. Inside, everything is one program:

1. **Prefill** (line 1): ``seed_episodes`` episodes of uniformly random actions fill the replay.
2. **Epochs** (lines 3-37), ``eval_every`` of them per *chunk* in a ``lax.scan``:
   ``train_steps * num_envs`` updates (world model, then behaviour; the train ratio of the paper,
   ``train_steps`` updates per collected episode, whatever the number of environments), then one
   episode per environment collected with the exploring policy. During collection the context
   FIFO is updated and ``l`` re-inferred at every step; the first ``context_size`` steps of an
   episode use random actions (the paper's initial context); actions are repeated
   ``action_repeat`` times (rewards summed).
3. **Evaluation** (lines 39-43) at the end of every chunk: ``eval_episodes`` episodes in parallel
   with the posterior mean of ``l`` and no exploration noise.

The host sees the run only in chunks (:class:`Trainer.chunk` returns per-epoch scalars); logging,
progress, checkpoints and the non-finite check happen between chunks (:mod:`hip_jax.run`).
For the physics, seeds x environments run on one flat batch axis (:mod:`hip_jax.batching`).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from hip_jax import envs, replay
from hip_jax.agent import Agent, AgentState
from hip_jax.batching import flat_vmap
from hip_jax.config import Config
from hip_jax.envs.wrappers import BatchedEnv


@struct.dataclass
class TrainState:
    """The whole state of one seed's run: what a checkpoint saves."""

    agent: AgentState
    buffer: replay.Buffer
    key: jax.Array
    epoch: jax.Array  # int32: epochs done
    env_steps: jax.Array  # int32: environment steps taken (action repeat included)


def _finite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)
              if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.array(True)


class Trainer:
    """Builds the environment and agent of a :class:`Config` and the pure pieces of Algorithm 1."""

    def __init__(self, config: Config):
        self.config = config
        e, t = config.env, config.train
        options = dict(e.ranges)
        if e.perturbations or e.schedule != "none":
            options.update(perturbations=e.perturbations, schedule=e.schedule, period=e.period)
        self.env = envs.make(e.name, **options)
        self.episode_steps = t.episode_steps(self.env.episode_length, e.action_repeat)
        self.agent = Agent(config.agent, self.env.observation_size, self.env.action_size,
                           self.env.task_size)
        # Physics on one flat batch axis even when the trainer is vmapped over seeds.
        self._reset = flat_vmap(self._reset_batch)
        self._step = flat_vmap(self._step_batch)
        self.prefill_rounds = math.ceil(t.seed_episodes / t.num_envs)
        self.num_chunks = t.num_chunks(self.env.episode_length, e.action_repeat)

    # ---------------------------------------------------------------------------- collection
    def _reset_batch(self, keys: jax.Array):
        """Reset a flat batch of environments (one key each), with BatchedEnv's info layout."""
        state = jax.vmap(self.env.reset)(keys)
        return BatchedEnv._with_info(state, last_obs=state.obs, first=jnp.ones_like(state.reward))

    def _step_batch(self, state, action: jax.Array):
        """One agent step (action repeat, no auto-reset: finished envs stay frozen)."""
        benv = BatchedEnv(self.env, action.shape[0], self.config.env.action_repeat,
                          auto_reset=False)
        return benv.step(state, action)

    def rollout(self, agent_state: AgentState, key: jax.Array, which: str, mode: str):
        """One episode in every environment of ``which`` ("collect" or "eval").

        ``mode``: "random" (uniform actions), "explore" or "eval" (see :meth:`Agent.act`).
        Returns the episodes in the replay's storage convention and the undiscounted returns.
        """
        cfg = self.config
        num = cfg.train.num_envs if which == "collect" else cfg.train.eval_episodes
        warmup = cfg.agent.context_size if cfg.train.context_warmup else 0
        agent, a_size = self.agent, self.env.action_size
        reset_key, loop_key = jax.random.split(key)
        env_state = self._reset(jax.random.split(reset_key, num))
        policy_state = agent.init_policy_state(num)

        def step(carry, t):
            env_state, ps, alive, key = carry
            key, act_key, rand_key = jax.random.split(key, 3)
            obs, task = env_state.obs, env_state.info["task"]
            random_action = jax.random.uniform(rand_key, (num, a_size), minval=-1.0, maxval=1.0)
            if mode == "random":
                action = random_action
            else:
                ps, action = agent.act(agent_state, ps, obs, task, act_key, mode)
                action = jnp.where(t < warmup, random_action, action)
                ps = ps.replace(prev_action=action)
            nxt = self._step(env_state, action)
            if mode != "random":
                ps = agent.observe_transition(ps, obs, action, nxt.reward, nxt.obs)
            row = dict(obs=nxt.obs, action=action, reward=nxt.reward * alive,
                       terminal=nxt.done * alive, task=nxt.info["task"])
            new_alive = alive * (1.0 - nxt.done)
            return (nxt, ps, new_alive, key), (row, alive)

        init = (env_state, policy_state, jnp.ones((num,), jnp.float32), loop_key)
        _, (rows, alive) = jax.lax.scan(step, init, jnp.arange(self.episode_steps))
        first = dict(obs=env_state.obs, action=jnp.zeros((num, a_size)),
                     reward=jnp.zeros((num,)), terminal=jnp.zeros((num,)),
                     task=env_state.info["task"])
        # [T, E, ...] -> [E, T + 1, ...], zeroing rows after termination.
        alive_rows = jnp.concatenate([jnp.ones((1, num)), alive], 0).T  # [E, T+1]

        def stack(name):
            x = jnp.concatenate([first[name][None], rows[name]], 0).swapaxes(0, 1)
            return x * alive_rows.reshape(alive_rows.shape + (1,) * (x.ndim - 2))

        length = alive_rows.sum(1).astype(jnp.int32)
        episodes = replay.Episodes(obs=stack("obs"), action=stack("action"),
                                   reward=stack("reward"), terminal=stack("terminal"),
                                   task=stack("task"), length=length)
        returns = episodes.reward.sum(1)
        env_steps = (length - 1).sum() * cfg.env.action_repeat
        return episodes, returns, env_steps

    # ---------------------------------------------------------------------------- the loop
    def init(self, key: jax.Array) -> TrainState:
        """Fresh parameters and a replay prefilled with random episodes (Algorithm 1, line 1)."""
        cfg = self.config
        agent_key, prefill_key, key = jax.random.split(key, 3)
        agent_state = self.agent.init(agent_key)
        buffer = replay.init(cfg.train.replay_capacity(self.env.episode_length,
                                                       cfg.env.action_repeat),
                             self.episode_steps + 1, self.env.observation_size,
                             self.env.action_size, self.env.task_size)

        def prefill(carry, k):
            buffer, steps = carry
            episodes, _, n = self.rollout(agent_state, k, "collect", "random")
            return (replay.insert(buffer, episodes), steps + n), None

        (buffer, steps), _ = jax.lax.scan(
            prefill, (buffer, jnp.zeros((), jnp.int32)),
            jax.random.split(prefill_key, self.prefill_rounds))
        return TrainState(agent_state, buffer, key, jnp.zeros((), jnp.int32), steps)

    def epoch(self, ts: TrainState) -> tuple[TrainState, dict]:
        """C updates, then one collected episode per environment (Algorithm 1, lines 4-37)."""
        cfg, a = self.config, self.config.agent
        key, update_key, collect_key = jax.random.split(ts.key, 3)

        def update(agent_state, k):
            sample_key, step_key = jax.random.split(k)
            batch = replay.sample(ts.buffer, sample_key, a.batch_size, a.seq_len, a.context_size)
            return self.agent.update(agent_state, batch, step_key)

        n_updates = cfg.train.train_steps * cfg.train.num_envs
        agent_state, metrics = jax.lax.scan(update, ts.agent,
                                            jax.random.split(update_key, n_updates))
        metrics = jax.tree_util.tree_map(jnp.mean, metrics)
        episodes, returns, steps = self.rollout(agent_state, collect_key, "collect", "explore")
        buffer = replay.insert(ts.buffer, episodes)
        env_steps = ts.env_steps + steps
        metrics.update(train_return=returns.mean(), env_steps=env_steps,
                       episode_length=episodes.length.mean().astype(jnp.float32) - 1.0,
                       params_finite=_finite((agent_state.wm_params, agent_state.actor_params,
                                              agent_state.critic_params)).astype(jnp.float32))
        ts = TrainState(agent_state, buffer, key, ts.epoch + 1, env_steps)
        return ts, metrics

    def evaluate(self, ts: TrainState, key: jax.Array) -> dict:
        """Mean undiscounted return of ``eval_episodes`` episodes, ``l`` = posterior mean."""
        _, returns, _ = self.rollout(ts.agent, key, "eval", "eval")
        return dict(eval_return=returns.mean(), eval_return_std=returns.std())

    def chunk(self, ts: TrainState) -> tuple[TrainState, dict]:
        """``eval_every`` epochs, then one evaluation: metrics with a leading epoch axis."""
        ts, metrics = jax.lax.scan(lambda s, _: self.epoch(s), ts, None,
                                   length=self.config.train.eval_every)
        key, eval_key = jax.random.split(ts.key)
        ts = ts.replace(key=key)
        evaluation = self.evaluate(ts, eval_key)
        return ts, {"epochs": metrics, "eval": evaluation}


def make_train(config: Config):
    """``train(key) -> (TrainState, metrics)``: the whole run as one pure function.

    ``metrics["epochs"]`` has leading axes ``[chunks, eval_every]``; ``metrics["eval"]``
    ``[chunks]``. Jit it, and vmap it over seeds: ``jax.jit(jax.vmap(train))(keys)``.
    """
    trainer = Trainer(config)

    def train(key: jax.Array):
        ts = trainer.init(key)
        return jax.lax.scan(lambda s, _: trainer.chunk(s), ts, None, length=trainer.num_chunks)

    return train
