"""The end-to-end jitted trainer: Algorithm 1 of the paper (Appendix B.2), on the accelerator.

Described in full in ``docs/design.md`` ("The trainer").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from hip_jax import envs
from hip_jax.config import Config
from hip_jax.envs.base import State
from hip_jax.envs.batching import flat_vmap
from hip_jax.envs.wrappers import BatchedEnv
from hip_jax.model import policy
from hip_jax.model.agent import Agent, AgentState
from hip_jax.model.policy import PolicyState
from hip_jax.model.update import behavior_diagnostics, update_step
from hip_jax.pytree import all_finite
from hip_jax.training import replay
from hip_jax.training.diagnostics import change_metrics, evaluation_metrics

MODES = ("random", "explore", "eval", "still")
# The key of the fixed evaluation episodes (``TrainConfig.eval_tasks="fixed"``): the same for
# every agent, seed and evaluation.
EVAL_SEED = 20261215
# folded into an epoch's update key for the batch of its behaviour diagnostics
DIAG_FOLD = 0x0D1A6


@struct.dataclass
class Collector:
    """The acting side of collection, carried across epochs (leading axis: environments)."""

    env: State  # the environments (BatchedEnv's info entries included)
    policy: PolicyState  # RSSM filter state, previous action and context FIFO
    ret: jax.Array  # [E] return of the running episode so far
    length: jax.Array  # [E] int32 agent steps of the running episode so far


@struct.dataclass
class TrainState:
    """The whole state of one seed's run: what a checkpoint saves."""

    agent: AgentState
    buffer: replay.Buffer
    collector: Collector
    key: jax.Array
    epoch: jax.Array  # int32: epochs done
    env_steps: jax.Array  # int32: environment steps taken (action repeat included)


class Trainer:
    """Builds the environment and agent of a :class:`Config` and the pure pieces of Algorithm 1."""

    def __init__(self, config: Config):
        self.config = config
        e, t = config.env, config.train
        self.env = env = envs.from_config(e, t.episode_length)  # validates name, episode_length
        r = e.action_repeat
        self.episode_steps = t.episode_steps(env.episode_length, r)  # evaluation episodes
        self.epoch_steps = t.epoch_agent_steps(env.episode_length, r)  # per env and epoch
        self.prefill_steps = t.prefill_agent_steps(r)
        self.num_epochs = t.num_epochs(env.episode_length, r)
        self.num_chunks = t.num_chunks(env.episode_length, r)
        self.capacity = t.replay_capacity(env.episode_length, r)
        if self.capacity < config.agent.seq_len and t.replay_steps:
            raise ValueError(f"TrainConfig.replay_steps={t.replay_steps} is invalid: allowed 0 "
                             f"or at least agent.seq_len ({config.agent.seq_len})")
        if self.capacity < config.agent.seq_len:  # the whole run is shorter than one sequence
            raise ValueError(
                f"the run collects {self.capacity} replay rows per environment, fewer than "
                f"agent.seq_len ({config.agent.seq_len}), with env.action_repeat={r} and "
                f"train.env_steps={t.env_steps}: allowed a smaller env.action_repeat or "
                "agent.seq_len, or a larger train.env_steps")
        self.agent = Agent(config.agent, env.observation_size, env.action_size, env.task_size)
        # Physics on one flat batch axis even when the trainer is vmapped over seeds.
        self._benvs: dict = {}
        self._reset = flat_vmap(lambda keys: self._benv(keys.shape[0], True).reset_keys(keys))
        self._step = flat_vmap(lambda s, a: self._benv(a.shape[0], True).step(s, a))
        self._step_frozen = flat_vmap(lambda s, a: self._benv(a.shape[0], False).step(s, a))
        count = t.eval_episodes
        self._reset_eval = flat_vmap(
            lambda keys: self._benv(keys.shape[0], False).reset_evaluation(keys, count))
        self._reset_to = flat_vmap(
            lambda keys, values: self._benv(keys.shape[0], False).reset_to(keys, values))

    def _benv(self, num: int, auto_reset: bool) -> BatchedEnv:
        """The batched wrapper for ``num`` environments, built once per size."""
        key = (num, auto_reset)
        if key not in self._benvs:
            self._benvs[key] = BatchedEnv(self.env, num, self.config.env.action_repeat,
                                          auto_reset=auto_reset)
        return self._benvs[key]

    def active_epochs(self, chunk: int) -> jax.Array:
        """The ``active`` mask of chunk ``chunk``: its epochs that are within the budget."""
        k = self.config.train.eval_every
        return jnp.arange(chunk * k, (chunk + 1) * k) < self.num_epochs

    # ---------------------------------------------------------------------------- collection
    def _first(self, env: State) -> replay.Steps:
        """Replay rows of the first observations of fresh episodes."""
        n = env.obs.shape[0]
        return replay.Steps(obs=env.obs, action=jnp.zeros((n, self.env.action_size)),
                            reward=jnp.zeros((n,)), terminal=jnp.zeros((n,)),
                            task=env.info["task"])

    def start_episodes(self, buffer: replay.Buffer, key: jax.Array
                       ) -> tuple[replay.Buffer, Collector]:
        """Fresh episodes in every environment of ``buffer`` (its first rows written, any
        running episode ended), with empty acting states: ``(buffer, collector)``."""
        n = buffer.num_envs
        env = self._reset(jax.random.split(key, n))
        buffer = replay.begin(buffer, self._first(env), jnp.ones((n,), bool))
        return buffer, Collector(env, policy.init_policy_state(self.agent, n), jnp.zeros((n,)),
                                 jnp.zeros((n,), jnp.int32))

    def collect(self, agent_state: AgentState | None, buffer: replay.Buffer,
                collector: Collector, key: jax.Array, steps: int, mode: str):
        """``steps`` agent steps in every collecting environment, written into the replay.

        ``mode``: "random" (uniform actions; ``agent_state`` may be None) or "explore". Returns
        ``(buffer, collector, stats)`` with the number, summed return and summed length (agent
        steps) of the episodes that ended.
        """
        if mode not in ("random", "explore"):
            raise ValueError(f"collect: mode={mode!r} is invalid: allowed 'random' or 'explore'")
        cfg, agent = self.config, self.agent
        warmup = cfg.agent.context_size if cfg.train.context_warmup else 0
        a_size = self.env.action_size

        def step(carry, k):
            buffer, col = carry
            act_key, rand_key = jax.random.split(k)
            env, ps = col.env, col.policy
            n = env.obs.shape[0]
            random_action = jax.random.uniform(rand_key, (n, a_size), minval=-1.0, maxval=1.0)
            if mode == "random":
                action = random_action
            else:
                ps, action = policy.act(agent, agent_state, ps, env.obs, env.info["task"],
                                        act_key, "explore")
                if warmup:
                    action = jnp.where((col.length < warmup)[:, None], random_action, action)
                    ps = ps.replace(prev_action=action)
            nxt = self._step(env, action)
            last_obs = nxt.info["last_obs"]
            ended = nxt.info["first"] > 0  # the episode ended; nxt already holds the next one
            buffer = replay.append(buffer, replay.Steps(
                obs=last_obs, action=action, reward=nxt.reward, terminal=nxt.done,
                task=nxt.info["step_task"]))
            buffer = replay.begin(buffer, self._first(nxt), ended)
            ps = policy.observe_transition(ps, env.obs, action, nxt.reward, last_obs)
            ps = policy.reset_policy_state(agent, ps, ended)
            ret, length = col.ret + nxt.reward, col.length + 1
            stats = (ended.sum(), jnp.sum(jnp.where(ended, ret, 0.0)),
                     jnp.sum(jnp.where(ended, length, 0)))
            col = Collector(nxt, ps, jnp.where(ended, 0.0, ret), jnp.where(ended, 0, length))
            return (buffer, col), stats

        (buffer, collector), (count, ret, length) = jax.lax.scan(
            step, (buffer, collector), jax.random.split(key, steps))
        return buffer, collector, dict(episodes=count.sum(), ret=ret.sum(), length=length.sum())

    def evaluation_starts(self, key: jax.Array, num: int, tasks) -> State:
        """The first states of ``num`` evaluation episodes: ``tasks="random"`` draws them from
        ``key``; ``"fixed"`` gives the fixed set of ``TrainConfig.eval_tasks`` (key
        :data:`EVAL_SEED`, tasks spread over the task space; ``num`` must be
        ``eval_episodes``), whatever ``key``; a dict (task family -> ``[num]`` values,
        ``Env.reset_to``) gives episodes of those tasks, the rest drawn from ``key``."""
        if isinstance(tasks, dict):
            return self._reset_to(jax.random.split(key, num), tasks)
        if tasks == "random":
            return self._reset(jax.random.split(key, num))
        if tasks != "fixed" or num != self.config.train.eval_episodes:
            raise ValueError(f"evaluation_starts: tasks={tasks!r}, num={num} is invalid: allowed "
                             f"'random', or 'fixed' with num={self.config.train.eval_episodes}")
        typed = jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
        base = jax.random.key(EVAL_SEED) if typed else jax.random.PRNGKey(EVAL_SEED)
        return self._reset_eval(jax.random.split(base, num))

    def run_episodes(self, agent_state: AgentState | None, key: jax.Array, num: int,
                     mode: str = "eval", trace: bool = False, tasks="random",
                     extras: tuple[str, ...] = ()):
        """``num`` whole episodes in parallel (no auto-reset), the policy acting from the first
        step: ``(returns [num], lengths [num] in agent steps)``. ``mode``: "eval" (posterior
        mean of ``l``, no noise), "explore", "random" (uniform actions) or "still" (zero
        actions: the standing-still reference; ``agent_state`` may be None for these two).
        ``tasks``: the episodes' starts, :meth:`evaluation_starts`.

        ``trace=True`` (not with "random") adds a third output, the per-step record of the
        episodes, time-major ``[T + 1, num, ...]`` with ``T = episode_steps``: ``alive`` (1
        where step t is a step of the episode: before it ended, and t < T), ``reward`` (received
        for the action of step t), ``reward_pred`` (the reward model at the posterior of step
        t), ``deter``/``stoch`` (that posterior's h and s), ``task`` (the oracle task vector in
        force at step t, ``info["task"]``), ``task_input`` (what the networks saw: the posterior
        mean of ``l`` in "eval", the oracle task; absent for vanilla) and, for HiP-Dreamer,
        ``task_var`` (the variance of p(l | C)), ``action_abs`` (the mean |action| of step
        t). Row T, past every episode's end (one more
        step is run), holds the posterior of the final observations of the episodes that ran
        to the time limit, so the reward that arrives with them is predicted too
        (:mod:`hip_jax.training.diagnostics`). ``extras`` (with ``trace``) adds ``"x_velocity"``
        (the robot's forward velocity after step t; locomotion robots) and ``"qpos"`` (the joint
        positions step t acts in, for videos).
        """
        if mode not in MODES:
            raise ValueError(f"run_episodes: mode={mode!r} is invalid: allowed one of {MODES}")
        if trace and mode in ("random", "still"):
            raise ValueError(f"run_episodes: trace=True is invalid with mode={mode!r}: allowed "
                             "'eval' or 'explore'")
        agent, a_size = self.agent, self.env.action_size
        reset_key, loop_key = jax.random.split(key)
        env = self.evaluation_starts(reset_key, num, tasks)
        ps = policy.init_policy_state(agent, num)
        steps = self.episode_steps

        def step(carry, x):
            env, ps, alive = carry
            k, t = x
            act_key, rand_key = jax.random.split(k)
            alive = alive * (t < steps)  # the extra row T is past every episode's end
            record = {}
            if mode == "random":
                action = jax.random.uniform(rand_key, (num, a_size), minval=-1.0, maxval=1.0)
            elif mode == "still":
                action = jnp.zeros((num, a_size))
            else:
                ps, action, info = policy.act_with_info(agent, agent_state, ps, env.obs,
                                                        env.info["task"], act_key, mode)
                if trace:
                    post = info["post"]
                    record = dict(reward_pred=policy.predict_reward(
                                      agent, agent_state, post, info["task_input"],
                                      info["post_action"]),
                                  deter=post.deter, stoch=post.stoch, task=env.info["task"])
                    if info["task_input"] is not None:
                        record["task_input"] = info["task_input"]
                    if "task_var" in info:
                        record["task_var"] = info["task_var"]
            nxt = self._step_frozen(env, action)
            ps = policy.observe_transition(ps, env.obs, action, nxt.reward, nxt.obs)
            reward = nxt.reward * alive
            ended = (nxt.done > 0) | (nxt.truncated > 0) | (nxt.info["nan"] > 0)
            alive_next = alive * (1.0 - ended.astype(alive.dtype))
            if trace:
                record.update(alive=alive, reward=nxt.reward,
                              action_abs=jnp.mean(jnp.abs(action), -1))
                if "x_velocity" in extras:
                    record["x_velocity"] = nxt.info["x_velocity"]
                if "qpos" in extras:
                    record["qpos"] = env.data.qpos
            return (nxt, ps, alive_next), (reward, alive, record)

        init = (env, ps, jnp.ones((num,), jnp.float32))
        # with trace, one step more than an episode has: its posterior predicts the last reward
        # (split(key, T + 1)[:T] == split(key, T): the episodes are the same as without)
        n = steps + 1 if trace else steps
        xs = (jax.random.split(loop_key, n), jnp.arange(n))
        _, (rewards, alive, record) = jax.lax.scan(step, init, xs)
        if trace:
            return rewards.sum(0), alive.sum(0), record
        return rewards.sum(0), alive.sum(0)

    # ---------------------------------------------------------------------------- the loop
    def init(self, key: jax.Array) -> TrainState:
        """Fresh parameters and a replay prefilled with random steps (Algorithm 1, line 1)."""
        cfg = self.config
        agent_key, env_key, prefill_key, fresh_key, key = jax.random.split(key, 5)
        agent_state = self.agent.init(agent_key)
        n = cfg.train.num_envs
        buffer = replay.init(n, self.capacity, self.env.observation_size,
                             self.env.action_size, self.env.task_size, cfg.agent.seq_len)
        buffer, col = self.start_episodes(buffer, env_key)
        buffer, _, _ = self.collect(None, buffer, col, prefill_key, self.prefill_steps, "random")
        buffer, col = self.start_episodes(buffer, fresh_key)  # the agent starts on fresh ones
        steps = jnp.asarray(n * self.prefill_steps * cfg.env.action_repeat, jnp.int32)
        return TrainState(agent_state, buffer, col, key, jnp.zeros((), jnp.int32), steps)

    def epoch(self, ts: TrainState) -> tuple[TrainState, dict]:
        """C updates, then ``epoch_steps`` collected steps per environment (lines 4-37)."""
        cfg, a = self.config, self.config.agent
        key, update_key, collect_key = jax.random.split(ts.key, 3)

        def update(agent_state, k):
            sample_key, step_key = jax.random.split(k)
            batch = replay.sample(ts.buffer, sample_key, a.batch_size, a.seq_len, a.context_size)
            return update_step(self.agent, agent_state, batch, step_key)

        n_updates = cfg.train.train_steps * cfg.train.num_envs
        agent_state, metrics = jax.lax.scan(update, ts.agent,
                                            jax.random.split(update_key, n_updates))
        metrics = jax.tree_util.tree_map(jnp.mean, metrics)
        # the behaviour diagnostics of the epoch's final agent, on a batch of their own (a key
        # folded out of the update key: every other draw stays as it was)
        diag_key, diag_sample_key = jax.random.split(jax.random.fold_in(update_key, DIAG_FOLD))
        batch = replay.sample(ts.buffer, diag_sample_key, a.batch_size, a.seq_len,
                              a.context_size)
        metrics.update(behavior_diagnostics(self.agent, agent_state, batch, diag_key))
        buffer, col, stats = self.collect(agent_state, ts.buffer, ts.collector, collect_key,
                                          self.epoch_steps, "explore")
        r = cfg.env.action_repeat
        env_steps = ts.env_steps + cfg.train.num_envs * self.epoch_steps * r
        done = jnp.maximum(stats["episodes"], 1).astype(jnp.float32)
        metrics.update(
            env_steps=env_steps, train_episodes=stats["episodes"].astype(jnp.float32),
            train_return=stats["ret"] / done,
            episode_length=stats["length"].astype(jnp.float32) * r / done,
            replay_starts=replay.num_starts(buffer).astype(jnp.float32),
            params_finite=all_finite((agent_state.wm_params, agent_state.actor_params,
                                   agent_state.critic_params)).astype(jnp.float32))
        ts = TrainState(agent_state, buffer, col, key, ts.epoch + 1, env_steps)
        return ts, metrics

    def evaluate(self, ts: TrainState, key: jax.Array, episodes: bool = False):
        """Mean undiscounted return and length (env steps) of ``eval_episodes`` episodes
        (``TrainConfig.eval_tasks``), the return of zero actions on the same episodes
        (``eval_return_still``: standing still, the reference a curve is read against), the
        mean |action| of the policy (``eval_action_abs``) and the diagnostics of
        :func:`hip_jax.training.diagnostics.evaluation_metrics` (``eval_reward_mse``;
        ``task_var_*`` and, with a task vector, ``task_r2`` for HiP-Dreamer; for
        ``schedule="intra"``, :func:`~hip_jax.training.diagnostics.change_metrics`).

        ``episodes=True``: ``(metrics, per_episode)`` with the per-episode ``return``,
        ``still``, ``action_abs`` ``[E]`` and ``task`` ``[E, K]`` (the oracle task vector at the
        first step), from which the runner reports the returns per task level
        (``Env.task_label``)."""
        t = self.config.train
        returns, lengths, record = self.run_episodes(ts.agent, key, t.eval_episodes, trace=True,
                                                     tasks=t.eval_tasks)
        # the same starts: the same reset key (split inside run_episodes), no policy
        still, _ = self.run_episodes(None, key, t.eval_episodes, "still", tasks=t.eval_tasks)
        alive = record["alive"]
        action_abs = (record["action_abs"] * alive).sum(0) / jnp.maximum(alive.sum(0), 1.0)
        metrics = dict(eval_return=returns.mean(), eval_return_std=returns.std(),
                       eval_return_still=still.mean(),
                       eval_length=lengths.mean() * self.config.env.action_repeat,
                       eval_action_abs=action_abs.mean(),
                       **evaluation_metrics(record, self.config.agent.task_source,
                                            self.env.task_size))
        if self.config.env.schedule == "intra":  # how fast l follows a change (Fig. 10)
            metrics.update(change_metrics(record, self.config.env.action_repeat,
                                          self.config.agent.task_source, self.env.task_size))
        if not episodes:
            return metrics
        # the per-episode return from the record (the same sum; the metrics above keep the
        # fusion they had without these outputs, so their values stay bit-identical)
        per_episode = (record["reward"] * alive).sum(0)
        return metrics, dict(returns=per_episode, still=still, action_abs=action_abs,
                             task=record["task"][0])

    def record_latents(self, agent_state: AgentState, key: jax.Array) -> dict:
        """The latent trajectories of ``eval_episodes`` evaluation episodes (paper, Appendix
        "Latent Space Visualizations"; :mod:`hip_jax.report.latents` draws them).

        Episode-major ``[eval_episodes, episode_steps, ...]``: ``valid`` (the step belongs to
        the episode), ``h`` (deter), ``s`` (stoch; ``concat(s, h)`` are the features the heads
        see), ``l`` (the task input used at the step: the posterior mean of ``l``, or the oracle
        task; absent for vanilla), ``task`` (the oracle task vector in force), ``reward`` (the
        reward that arrived with the step's observation, 0 at the first step) and
        ``reward_pred`` (the reward model's prediction of it).
        """
        t = self.config.train
        _, _, rec = self.run_episodes(agent_state, key, t.eval_episodes, trace=True,
                                      tasks=t.eval_tasks)
        arrived = jnp.concatenate([jnp.zeros_like(rec["reward"][:1]), rec["reward"][:-1]])
        out = dict(valid=rec["alive"], h=rec["deter"], s=rec["stoch"], task=rec["task"],
                   reward=arrived, reward_pred=rec["reward_pred"])
        if "task_input" in rec:
            out["l"] = rec["task_input"]
        steps = self.episode_steps
        return {k: jnp.swapaxes(v[:steps], 0, 1) for k, v in out.items()}

    def chunk(self, ts: TrainState, active: jax.Array | None = None) -> tuple[TrainState, dict]:
        """``eval_every`` epochs (those where ``active`` [eval_every] is false are skipped and
        report zeros), then one evaluation: ``{"epochs": metrics with a leading epoch axis,
        "eval": the evaluation's metrics, "episodes": its per-episode values}``."""
        k = self.config.train.eval_every
        active = jnp.ones((k,), bool) if active is None else active
        shapes = jax.eval_shape(self.epoch, ts)[1]

        def skip(s):
            return s, jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)

        ts, metrics = jax.lax.scan(lambda s, a: jax.lax.cond(a, self.epoch, skip, s), ts, active)
        key, eval_key = jax.random.split(ts.key)
        ts = ts.replace(key=key)
        evaluation, episodes = self.evaluate(ts, eval_key, episodes=True)
        return ts, {"epochs": metrics, "eval": evaluation, "episodes": episodes}

