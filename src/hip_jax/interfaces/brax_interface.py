"""Every hip_jax environment as a ``brax.envs.Env``, for Brax's training agents and wrappers.

Described in full in ``docs/interfaces.md`` ("The Brax interface").
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env as _BraxEnv
from brax.envs.base import State as BraxState

from hip_jax.interfaces import named

_FIRST = ("first_pipeline_state", "first_obs")  # brax.envs.wrappers.training.AutoResetWrapper's


class BraxEnv(_BraxEnv):
    """A native hip_jax environment behind Brax's ``Env`` interface (module docstring).

    Attributes:
      native: the wrapped :class:`hip_jax.envs.base.Env`.
      task_in_obs: whether the task vector is appended to the observation.
      episode_length, task_size, dt: the native environment's (environment steps, task vector
        size, seconds per step).
    """

    def __init__(self, native, task_in_obs: bool = False):
        if not isinstance(task_in_obs, bool):
            raise ValueError(f"task_in_obs={task_in_obs!r} is invalid: allowed True or False")
        self.native, self.task_in_obs = native, task_in_obs
        self.episode_length, self.task_size = native.episode_length, native.task_size
        self.dt = native.dt

    def __repr__(self) -> str:
        return f"BraxEnv({self.native!r}, task_in_obs={self.task_in_obs})"

    @property
    def observation_size(self) -> int:
        return named.observation_size(self.native, self.task_in_obs)

    @property
    def action_size(self) -> int:
        return self.native.action_size

    @property
    def backend(self) -> str:
        return "mjx"

    def _state(self, native_state, info: dict, metrics: dict) -> BraxState:
        # the entries a wrapper added (EvalWrapper's "reward") stay: scans need fixed keys
        metrics = {**metrics, **{k: v for k, v in native_state.info.items() if k != "task"}}
        return BraxState(pipeline_state=native_state,
                         obs=named.observation(native_state, self.task_in_obs),
                         reward=native_state.reward, done=native_state.done, metrics=metrics,
                         info={**info, "task": native_state.info["task"]})

    def reset(self, rng: jax.Array) -> BraxState:
        """A new episode of one environment from the key ``rng`` (native ``reset``)."""
        return self._state(self.native.reset(rng), {}, {})

    def step(self, state: BraxState, action: jax.Array) -> BraxState:
        """One environment step (native ``step``), and under Brax's auto-reset wrapper the
        fresh episode it restarts from (module docstring)."""
        nxt = self.native.step(state.pipeline_state, action)
        info = dict(state.info)
        if all(k in info for k in _FIRST):
            fresh = self.native.reset(jax.random.split(nxt.key)[1])
            info["first_pipeline_state"] = fresh
            info["first_obs"] = named.observation(fresh, self.task_in_obs)
        return self._state(nxt, info, state.metrics)


def _device_put_replicated(x, devices):
    """``jax.device_put_replicated`` as JAX's pmap migration guide writes it: every leaf stacked
    once per device, the stack's axis sharded over ``devices``. The mesh axis is named ``"i"``,
    the axis of Brax's ``pmap`` calls: arrays then carry the sharding type that ``pmap`` outputs
    carry, so Brax's jitted evaluation is not traced again for a new type (it is traced once more
    anyway: its first state comes from an unsharded reset)."""
    sharding = jax.sharding.NamedSharding(jax.sharding.Mesh(np.array(devices), ("i",)),
                                          jax.sharding.PartitionSpec("i"))
    return jax.tree.map(lambda y: jax.device_put(jnp.stack([y] * len(devices)), sharding), x)


@contextlib.contextmanager
def brax_training_compat():
    """A ``with`` block in which Brax 0.14.2's training agents run on JAX 0.10 (module
    docstring): ``jax.device_put_replicated`` exists inside it, and is removed again after it
    (nothing is changed on a JAX that still has it)."""
    try:
        jax.device_put_replicated  # noqa: B018  (JAX 0.10: an AttributeError)
    except AttributeError:
        jax.device_put_replicated = _device_put_replicated
        try:
            yield
        finally:
            del jax.device_put_replicated
    else:
        yield


def brax_env(name: str, *, task_in_obs: bool = False, **overrides) -> BraxEnv:
    """The environment or experiment ``name`` as a ``brax.envs.Env`` (module docstring).

    Args:
      name: an environment of ``hip_jax.envs.names()`` or an experiment of
        ``hip_jax.experiments.names()`` (:mod:`hip_jax.interfaces.named`).
      task_in_obs: append the oracle task vector to the observation (the model-free Oracle).
      **overrides: the command line's environment overrides (``period=100``,
        ``episode_length=500``, ``perturbations=("wind",)``; ``named.OPTIONS``).

    Raises:
      ValueError: a bad name, override key or value, with the command line's message.
    """
    return BraxEnv(named.make(name, **overrides), task_in_obs)
