"""The batched training wrapper: E environments, action repeat R, auto-reset, in one jitted call.

Described in full in ``docs/environments.md`` ("The batched wrapper").
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from hip_jax.checks import check_int
from hip_jax.envs.base import State
from hip_jax.pytree import tree_where

WRAPPER_INFO = ("last_obs", "first", "step_task")


def _finished(state: State) -> jax.Array:
    return (state.done > 0) | (state.truncated > 0) | (state.info["nan"] > 0)


class BatchedEnv:
    """A batch of environments with action repeat and auto-reset (see the module docstring).

    Attributes:
      env: the wrapped single environment.
      batch_shape: leading axes of every state leaf (``(num_envs,)`` for an int).
      num_envs: ``prod(batch_shape)``; action_repeat, auto_reset: as given.
      observation_size, action_size, task_size: the wrapped environment's.
      episode_length: agent steps per episode, ``ceil(env.episode_length / action_repeat)``.
      dt: seconds of simulated time per agent step.
    """

    def __init__(self, env, num_envs, action_repeat: int = 1, auto_reset: bool = True):
        shape = (num_envs,) if not isinstance(num_envs, (tuple, list)) else tuple(num_envs)
        if not shape:
            raise ValueError(f"num_envs={num_envs!r} is invalid: allowed an integer >= 1 or a "
                             "tuple of them")
        shape = tuple(check_int("num_envs", n) for n in shape)
        action_repeat = check_int("action_repeat", action_repeat)
        if not isinstance(auto_reset, bool):
            raise ValueError(f"auto_reset={auto_reset!r} is invalid: allowed True or False")
        self.env, self.batch_shape, self.num_envs = env, shape, math.prod(shape)
        self.action_repeat, self.auto_reset = action_repeat, auto_reset
        self.observation_size, self.action_size = env.observation_size, env.action_size
        self.task_size = env.task_size
        self.episode_length = -(-env.episode_length // action_repeat)
        self.dt = env.dt * action_repeat

    def _flat(self, tree):
        k = len(self.batch_shape)
        return jax.tree.map(lambda x: x.reshape((self.num_envs,) + x.shape[k:]), tree)

    def _unflat(self, tree):
        return jax.tree.map(lambda x: x.reshape(self.batch_shape + x.shape[1:]), tree)

    @staticmethod
    def _with_info(state: State, **extra) -> State:
        info = {k: v for k, v in state.info.items() if k not in WRAPPER_INFO}
        return state.replace(info={**info, **extra})

    def reset(self, key: jax.Array) -> State:
        """Resets every environment, each with its own key; leaves ``[*batch_shape, ...]``."""
        return self._unflat(self.reset_keys(jax.random.split(key, self.num_envs)))

    def reset_keys(self, keys: jax.Array) -> State:
        """Resets one environment per key of ``keys`` ``[n]`` (any n: a flat batch), with the
        wrapper's ``info`` entries (``first`` 1, ``last_obs`` and ``step_task`` of the reset)."""
        return self._started(jax.vmap(self.env.reset)(keys))

    def reset_evaluation(self, keys: jax.Array, count: int) -> State:
        """:meth:`reset_keys` of a fixed evaluation set (``Env.reset_evaluation``): the flat
        batch ``keys [n]`` holds ``n / count`` copies of a set of ``count`` episodes, episode
        ``i`` of it at the positions ``i mod count``."""
        index = jnp.arange(keys.shape[0]) % count
        return self._started(
            jax.vmap(lambda k, i: self.env.reset_evaluation(k, i, count))(keys, index))

    def reset_to(self, keys: jax.Array, values: dict) -> State:
        """:meth:`reset_keys` of episodes with given tasks (``Env.reset_to``): ``values`` maps a
        task family to one value per key (``[n]``)."""
        return self._started(jax.vmap(self.env.reset_to)(keys, values))

    def _started(self, states: State) -> State:
        """Fresh episodes with the wrapper's ``info`` entries of a reset."""
        return self._with_info(states, last_obs=states.obs, first=jnp.ones_like(states.reward),
                               step_task=states.info["task"])

    def _repeat(self, state: State, action: jax.Array) -> State:
        """One agent step of one environment: R environment steps, frozen once finished."""
        fin0 = jnp.zeros((), bool) if self.auto_reset else _finished(state)

        def body(carry, _):
            st, total, fin, used = carry
            used = jnp.where(fin, used, st.info["task"])  # in force during this substep
            nxt = self.env.step(st, action)
            st = tree_where(fin, st, nxt)
            total = total + jnp.where(fin, 0.0, nxt.reward).astype(total.dtype)
            return (st, total, fin | _finished(st), used), None

        total0 = jnp.zeros_like(state.reward)
        (state, total, _, used), _ = jax.lax.scan(
            body, (state, total0, fin0, state.info["task"]), None, length=self.action_repeat)
        return self._with_info(state.replace(reward=total), step_task=used)

    def step(self, state: State, action: jax.Array) -> State:
        """One agent step of every environment (see the module docstring for the outputs)."""
        action = jnp.asarray(action)
        want = self.batch_shape + (self.action_size,)
        if action.shape != want:
            raise ValueError(f"action of shape {action.shape}: expected {want} "
                             "(batch_shape + (action_size,))")
        flat = self._with_info(self._flat(state))
        out = jax.vmap(self._repeat)(flat, action.reshape((self.num_envs, self.action_size)))
        finished = _finished(out)
        last_obs = out.obs
        if self.auto_reset:
            def reset_finished(st):
                keys = jax.vmap(jax.random.split)(st.key)
                fresh = jax.vmap(self.env.reset)(keys[:, 1])
                return tree_where(finished, fresh, st)

            core = self._with_info(out)  # the env's own info entries, as a reset has them
            new = jax.lax.cond(jnp.any(finished), reset_finished, lambda st: st, core)
            info = {**out.info, "task": new.info["task"]}  # the rest describes the transition
            new = new.replace(reward=out.reward, done=out.done, truncated=out.truncated,
                              info=info)
            first = finished.astype(out.reward.dtype)
        else:
            new, first = out, jnp.zeros_like(out.reward)
        return self._unflat(self._with_info(new, last_obs=last_obs, first=first,
                                            step_task=out.info["step_task"]))


def wrap(env, num_envs, action_repeat: int = 1, auto_reset: bool = True) -> BatchedEnv:
    """``BatchedEnv(env, num_envs, action_repeat, auto_reset)``; bad values raise ValueError."""
    return BatchedEnv(env, num_envs, action_repeat, auto_reset)
