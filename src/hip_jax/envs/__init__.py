"""Environments: pure ``reset``/``step`` functions over a ``State`` pytree, on MuJoCo MJX.

``make(name, perturbations=(), schedule="none", period=200, **ranges)`` builds one environment
(see :mod:`hip_jax.envs.registry`); ``names()`` lists the names it accepts; ``wrap`` batches an
environment with action repeat and auto-reset (:mod:`hip_jax.envs.wrappers`);
``from_config(env_config, episode_length)`` is the one constructor from a config (the trainer's
and the interfaces'). For code outside hip_jax, :mod:`hip_jax.interfaces` gives these
environments as Brax and Gymnasium environments, by environment or experiment name.
"""

from hip_jax.envs import _mjx  # noqa: F401  (first: MJX without Warp's import messages)
from hip_jax.envs.base import Env, State
from hip_jax.envs.perturbations import DEFAULT_RANGES, FAMILIES, SCHEDULES
from hip_jax.envs.registry import from_config, make, names
from hip_jax.envs.wrappers import BatchedEnv, wrap

__all__ = [
    "DEFAULT_RANGES",
    "FAMILIES",
    "SCHEDULES",
    "BatchedEnv",
    "Env",
    "State",
    "from_config",
    "make",
    "names",
    "wrap",
]
