"""Environments: pure ``reset``/``step`` functions over a ``State`` pytree, on MuJoCo MJX.

``make(name, perturbations=(), schedule="none", period=200, **ranges)`` builds one environment
(see :mod:`hip_jax.envs.registry`); ``names()`` lists the names it accepts; ``wrap`` batches an
environment with action repeat and auto-reset (:mod:`hip_jax.envs.wrappers`).

For code outside hip_jax: ``brax_env(name, **overrides)`` (a ``brax.envs.Env``),
``gymnasium_vector_env(name, num_envs, **overrides)`` (a ``gymnasium.vector.VectorEnv``) and
``gymnasium_env(name, **overrides)`` (a ``gymnasium.Env``) take an environment or experiment name
and the command line's overrides (:mod:`hip_jax.envs.named`). Brax and Gymnasium are imported when
one of them is first called, not with this package.
"""

from hip_jax.envs import _mjx  # noqa: F401  (first: MJX without Warp's import messages)
from hip_jax.envs.base import Env, State
from hip_jax.envs.perturbations import DEFAULT_RANGES, FAMILIES, SCHEDULES
from hip_jax.envs.registry import make, names
from hip_jax.envs.wrappers import BatchedEnv, wrap


def brax_env(name: str, *, task_in_obs: bool = False, **overrides):
    """``name`` as a ``brax.envs.Env`` (:func:`hip_jax.envs.brax_interface.brax_env`)."""
    from hip_jax.envs import brax_interface

    return brax_interface.brax_env(name, task_in_obs=task_in_obs, **overrides)


def gymnasium_vector_env(name: str, num_envs: int, *, task_in_obs: bool = False,
                         **overrides):
    """``num_envs`` copies of ``name`` as one ``gymnasium.vector.VectorEnv``
    (:func:`hip_jax.envs.gymnasium_interface.gymnasium_vector_env`)."""
    from hip_jax.envs import gymnasium_interface

    return gymnasium_interface.gymnasium_vector_env(name, num_envs, task_in_obs=task_in_obs,
                                                    **overrides)


def gymnasium_env(name: str, *, task_in_obs: bool = False, **overrides):
    """``name`` as a ``gymnasium.Env`` (:func:`hip_jax.envs.gymnasium_interface.gymnasium_env`)."""
    from hip_jax.envs import gymnasium_interface

    return gymnasium_interface.gymnasium_env(name, task_in_obs=task_in_obs, **overrides)


__all__ = [
    "DEFAULT_RANGES",
    "FAMILIES",
    "SCHEDULES",
    "BatchedEnv",
    "Env",
    "State",
    "brax_env",
    "gymnasium_env",
    "gymnasium_vector_env",
    "make",
    "names",
    "wrap",
]
