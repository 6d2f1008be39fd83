"""Every hip_jax environment as a Gymnasium 1.x environment: NumPy in and out, compiled once.

Described in full in ``docs/interfaces.md`` ("The Gymnasium interface").
"""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from hip_jax.checks import check_int
from hip_jax.envs.locomotion import LocomotionEnv
from hip_jax.interfaces import named
from hip_jax.pytree import tree_where


def _spaces(native, task_in_obs: bool) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """(observation space, action space) of one environment (module docstring)."""
    if not isinstance(task_in_obs, bool):
        raise ValueError(f"task_in_obs={task_in_obs!r} is invalid: allowed True or False")
    size = named.observation_size(native, task_in_obs)
    obs = gym.spaces.Box(-np.inf, np.inf, (size,), np.float32)
    if isinstance(native, LocomotionEnv):  # Gymnasium's MujocoEnv: the actuators' ctrlrange
        bounds = np.asarray(native.mj_model.actuator_ctrlrange, np.float32)
        low, high = bounds[:, 0], bounds[:, 1]
    else:  # DMC: actions are clipped to [-1, 1] (then scaled by the task)
        low = -np.ones(native.action_size, np.float32)
        high = np.ones(native.action_size, np.float32)
    return obs, gym.spaces.Box(low, high, (native.action_size,), np.float32)


def _outputs(native_state, task_in_obs: bool) -> dict:
    """What a call returns, as arrays: observation, task vector and the native scalars."""
    extras = {k: v for k, v in native_state.info.items() if k != "task"}
    return dict(obs=named.observation(native_state, task_in_obs),
                task=native_state.info["task"], extras=extras)


def _checked_action(env, action, what: str, expected: str = "") -> np.ndarray:
    """``action`` as float32 of ``env.action_space``'s shape, once ``env`` has been reset
    (``ResetNeeded`` before, ``ValueError`` naming the shapes otherwise)."""
    if env.state is None:
        raise gym.error.ResetNeeded("call reset() before step()")
    action = np.asarray(action, np.float32)
    if action.shape != env.action_space.shape:
        raise ValueError(f"{what} of shape {action.shape}: expected "
                         f"{env.action_space.shape}{expected}")
    return action


def _no_options(options) -> None:
    if options:
        raise ValueError(f"reset options {options!r} are not supported: allowed None")


class GymnasiumEnv(gym.Env):
    """One native hip_jax environment behind ``gymnasium.Env`` (module docstring).

    Attributes:
      native: the wrapped :class:`hip_jax.envs.base.Env`; task_in_obs: as given.
      state: the native state of the running episode (None before the first reset).
    """

    metadata = {"render_modes": []}

    def __init__(self, native, task_in_obs: bool = False):
        self.observation_space, self.action_space = _spaces(native, task_in_obs)
        self.native, self.task_in_obs, self.state = native, task_in_obs, None

        def reset(key):
            state = native.reset(key)
            return state, _outputs(state, task_in_obs)

        def step(state, action):
            nxt = native.step(state, action)
            return nxt, {**_outputs(nxt, task_in_obs), "reward": nxt.reward,
                         "terminated": nxt.done > 0, "truncated": nxt.truncated > 0}

        self._reset, self._step = jax.jit(reset), jax.jit(step)

    def __repr__(self) -> str:
        return f"GymnasiumEnv({self.native!r}, task_in_obs={self.task_in_obs})"

    def _info(self, out: dict) -> dict:
        return {"task": np.array(out["task"]), **{k: float(v) for k, v in out["extras"].items()}}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A new episode from ``PRNGKey(seed)`` (a seed drawn from ``np_random`` if None)."""
        _no_options(options)
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**31))
        self.state, out = self._reset(jax.random.PRNGKey(seed))
        out = jax.device_get(out)
        return np.array(out["obs"]), self._info(out)

    def step(self, action):
        """One environment step: ``(obs, reward, terminated, truncated, info)``."""
        action = _checked_action(self, action, "action")
        self.state, out = self._step(self.state, action)
        out = jax.device_get(out)
        return (np.array(out["obs"]), float(out["reward"]), bool(out["terminated"]),
                bool(out["truncated"]), self._info(out))


class GymnasiumVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` copies of a native environment as one ``gymnasium.vector.VectorEnv``,
    stepped by one jitted ``vmap`` (module docstring: seeds, next-step autoreset).

    Attributes:
      native, num_envs, task_in_obs: as given.
      state: the batched native state (leaves ``[num_envs, ...]``; None before the first reset).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, native, num_envs: int, task_in_obs: bool = False):
        self.num_envs = check_int("num_envs", num_envs)
        self.single_observation_space, self.single_action_space = _spaces(native, task_in_obs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.native, self.task_in_obs = native, task_in_obs
        self.state, self._pending = None, None

        def reset(keys):
            state = jax.vmap(native.reset)(keys)
            return state, _outputs(state, task_in_obs)

        def step(state, pending, action):
            stepped = jax.vmap(native.step)(state, action)

            def restart(st):  # the environments whose episode ended at the previous call
                keys = jax.vmap(lambda k: jax.random.split(k)[1])(state.key)
                return tree_where(pending, jax.vmap(native.reset)(keys), st)

            new = jax.lax.cond(jnp.any(pending), restart, lambda st: st, stepped)
            terminated = (stepped.done > 0) & ~pending
            truncated = (stepped.truncated > 0) & ~pending
            out = {**_outputs(new, task_in_obs), "terminated": terminated,
                   "truncated": truncated, "reward": jnp.where(pending, 0.0, stepped.reward)}
            return new, terminated | truncated, out

        self._reset, self._step = jax.jit(reset), jax.jit(step)

    def __repr__(self) -> str:
        return (f"GymnasiumVectorEnv({self.native!r}, num_envs={self.num_envs}, "
                f"task_in_obs={self.task_in_obs})")

    def _keys(self, seed) -> jax.Array:
        if seed is None:
            seed = int(self.np_random.integers(2**31))
        if isinstance(seed, (list, tuple, np.ndarray)):
            if len(seed) != self.num_envs:
                raise ValueError(f"{len(seed)} seeds for {self.num_envs} environments: "
                                 "expected one int, or one per environment")
            return jnp.stack([jax.random.PRNGKey(int(s)) for s in seed])
        return jax.random.split(jax.random.PRNGKey(seed), self.num_envs)

    def _info(self, out: dict) -> dict:
        info = {"task": np.array(out["task"])}
        info.update({k: np.array(v) for k, v in out["extras"].items()})
        mask = {f"_{k}": np.ones(self.num_envs, bool) for k in info}  # every env has every key
        return {**info, **mask}

    def reset(self, *, seed=None, options: dict | None = None):
        """New episodes in every environment (module docstring: which keys ``seed`` gives)."""
        _no_options(options)
        super().reset(seed=int(seed) if isinstance(seed, (int, np.integer)) else None)
        self.state, out = self._reset(self._keys(seed))
        self._pending = jnp.zeros(self.num_envs, bool)
        out = jax.device_get(out)
        return np.array(out["obs"]), self._info(out)

    def step(self, actions):
        """One environment step of every environment (next-step autoreset)."""
        actions = _checked_action(self, actions, "actions", " (num_envs, action_size)")
        self.state, self._pending, out = self._step(self.state, self._pending, actions)
        out = jax.device_get(out)
        return (np.array(out["obs"]), np.asarray(out["reward"], np.float64),
                np.array(out["terminated"]), np.array(out["truncated"]), self._info(out))


def gymnasium_env(name: str, *, task_in_obs: bool = False, **overrides) -> GymnasiumEnv:
    """The environment or experiment ``name`` as a ``gymnasium.Env`` (module docstring);
    ``overrides`` as :func:`hip_jax.interfaces.named.make`. Bad values raise ``ValueError``."""
    return GymnasiumEnv(named.make(name, **overrides), task_in_obs)


def gymnasium_vector_env(name: str, num_envs: int, *, task_in_obs: bool = False,
                         **overrides) -> GymnasiumVectorEnv:
    """``num_envs`` copies of ``name`` as a ``gymnasium.vector.VectorEnv`` (module docstring);
    ``overrides`` as :func:`hip_jax.interfaces.named.make`. Bad values raise ``ValueError``."""
    check_int("num_envs", num_envs)
    return GymnasiumVectorEnv(named.make(name, **overrides), num_envs, task_in_obs)
