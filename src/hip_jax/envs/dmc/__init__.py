"""DeepMind Control Suite on MJX (Appendix C.2): the single tasks and the paper's multi-task
benchmarks. :mod:`~hip_jax.envs.dmc.env` is the environment, :mod:`~hip_jax.envs.dmc.domains`
the physics of each domain, :mod:`~hip_jax.envs.dmc.tasks` the rewards."""

from hip_jax.envs.dmc.env import EPISODE_LENGTH, DMCEnv, make, make_multitask, names

__all__ = ["EPISODE_LENGTH", "DMCEnv", "make", "make_multitask", "names"]
