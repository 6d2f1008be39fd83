"""The environment protocol shared by every hip_jax environment.

An environment is a pair of pure functions over a :class:`State` pytree:

    state = env.reset(key)            # one environment, jit- and vmap-able
    state = env.step(state, action)   # one environment step (frame skip included)

Everything that changes between episodes or within them (the perturbation parameters in force, the
task of a multi-task benchmark) lives in ``State.params``, so resampling is a ``jnp.where`` inside
the compiled step, never a Python branch or a new model. ``State.info["task"]`` is the oracle task
vector (Appendix C of the paper) of fixed size ``env.task_size``.

Batching is by ``jax.vmap`` or by :mod:`hip_jax.envs.wrappers` (action repeat, auto-reset).
"""

from __future__ import annotations

from typing import Any, Protocol

import jax
from flax import struct


@struct.dataclass
class State:
    """The state of one environment (or a batch of them, with leading batch axes).

    Attributes:
      data: the ``mjx.Data`` of the physics.
      obs: observation, float32 ``[observation_size]``.
      reward: reward of the last step, float32 scalar.
      done: termination (1.0 when the episode ended by a terminal condition), float32 scalar.
      truncated: 1.0 when the episode ended by the time limit, float32 scalar.
      step: environment steps taken in this episode, int32 scalar.
      params: the perturbation parameters in force (a dict of arrays).
      key: the environment's own PRNG key (for resampling at reset and within episodes).
      info: extra per-step values; always holds ``"task"`` (the oracle task vector, float32
        ``[task_size]``) and ``"nan"`` (1.0 when the physics produced a non-finite value and the
        episode was ended).
    """

    data: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    truncated: jax.Array
    step: jax.Array
    params: dict
    key: jax.Array
    info: dict


class Env(Protocol):
    """What every environment exposes."""

    observation_size: int
    action_size: int
    task_size: int
    episode_length: int  # environment steps before truncation (1000 for the paper's tasks)
    dt: float  # seconds of simulated time per environment step

    def reset(self, key: jax.Array) -> State: ...

    def reset_evaluation(self, key: jax.Array, index: jax.Array, count: int) -> State:
        """Episode ``index`` of a fixed set of ``count`` evaluation episodes, whose tasks cover
        the task space (target velocities spread over their range, every DMC task); with the
        same keys, the same episodes for every agent and every evaluation."""
        ...

    def reset_to(self, key: jax.Array, values: dict) -> State:
        """An episode with the task ``values`` (task family -> scalar: a perturbation's value,
        a DMC ``"skill"`` id); the rest drawn from ``key`` as at any reset."""
        ...

    def step(self, state: State, action: jax.Array) -> State: ...

    def task_label(self, task) -> str | None:
        """A short name of the task level of the oracle task vector ``task`` (NumPy, host
        side) that the returns are reported by (``"target_velocity=2"``, a DMC skill's name),
        or None where tasks have no such levels (continuous dynamics changes)."""
        ...
