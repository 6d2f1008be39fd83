"""``make`` and ``names``: every environment hip_jax provides, by name.

Locomotion robots (:mod:`hip_jax.envs.locomotion`, Gymnasium v5) and the DeepMind Control
Suite (:mod:`hip_jax.envs.dmc`) are the two families of names. :func:`from_config` builds the
environment of an :class:`~hip_jax.config.EnvConfig`: the one constructor from a config, which
the trainer and the outside interfaces (:mod:`hip_jax.interfaces.named`) share.
"""

from __future__ import annotations

from hip_jax.config import DEFAULT_PERIOD, EnvConfig, TrainConfig
from hip_jax.envs import dmc, locomotion


def names() -> tuple[str, ...]:
    """Every name :func:`make` accepts: the locomotion robots, then the DMC environments."""
    return tuple(locomotion.ROBOTS) + tuple(dmc.names())


def make(name: str, perturbations=(), schedule: str = "none", period: int = DEFAULT_PERIOD,
         **ranges):
    """Builds the environment ``name`` (one of :func:`names`).

    Args:
      name: ``halfcheetah``, ``hopper``, ``walker2d`` or a DMC name.
      perturbations: families of :data:`hip_jax.envs.perturbations.FAMILIES` (a string or a
        tuple of them), in any order; the oracle vector uses the canonical order.
      schedule: ``none`` (nominal robot, no family allowed), ``inter`` (new values at every
        reset) or ``intra`` (also every ``period`` environment steps).
      period: environment steps between intra-episode changes, an int > 0.
      **ranges: ``<family>=(low, high)`` overrides of the paper's ranges
        (``wind=(-10, 10)`` N, ``joint=(-20, 20)`` Nm, ``mass=(0.1, 2.5)``,
        ``friction=(0.1, 3.9)``, ``target_velocity=(-6, 6)`` m/s); ``mass_subset``
        (``"random"`` or ``"all"``); ``levels`` (0: continuous values; k >= 2: k evenly
        spaced values of each range); ``episode_length`` (default 1000); the MuJoCo solver
        options ``solver_iterations``, ``ls_iterations`` (ints >= 1, 0 = the environment's
        default: ``locomotion.SOLVER_DEFAULTS``, for DMC the model file's 100/50) and
        ``eulerdamp`` (bool, default True), see :mod:`hip_jax.envs.solver`.

    Returns:
      an environment following :class:`hip_jax.envs.base.Env`.

    Raises:
      ValueError: for an unknown name, family, schedule or keyword, a range with low > high,
        ``period <= 0`` and the other bad values listed in ``perturbations.parse_config``,
        before any model is loaded or anything compiled.
    """
    if isinstance(name, str) and name in locomotion.ROBOTS:
        return locomotion.make(name, perturbations, schedule, period, **ranges)
    if isinstance(name, str) and name in dmc.names():
        kwargs = dict(ranges)
        # forward only what differs from the defaults: DMC validates what it accepts
        if perturbations not in ((), [], None):
            kwargs["perturbations"] = perturbations
        if schedule != "none":
            kwargs["schedule"] = schedule
        if period != DEFAULT_PERIOD:
            kwargs["period"] = period
        return dmc.make(name, **kwargs)
    raise ValueError(f"unknown environment {name!r}; allowed: {names()}")


def options(env: EnvConfig) -> dict:
    """The keywords of :func:`make` for ``env``: its ranges, and its families, schedule, period,
    levels and solver options where they differ from the defaults."""
    kwargs = dict(env.ranges)
    if env.perturbations or env.schedule != "none":
        kwargs.update(perturbations=env.perturbations, schedule=env.schedule, period=env.period)
    for field, default in (("solver_iterations", 0), ("ls_iterations", 0), ("eulerdamp", True),
                           ("levels", 0)):
        if getattr(env, field) != default:
            kwargs[field] = getattr(env, field)
    return kwargs


def from_config(env: EnvConfig, episode_length: int = 0):
    """The environment of ``env``, with episodes of ``episode_length`` environment steps (0: the
    environment's own, 1,000; ``TrainConfig.episode_length``, checked as
    ``TrainConfig.episode_env_steps`` checks it). Bad values raise the ``ValueError`` that
    names the field, before anything compiles."""
    if env.name not in names():  # the message names the field, as the config's do
        raise ValueError(f"EnvConfig.name={env.name!r} is invalid: allowed one of {names()}")
    kwargs = options(env)
    own = dmc.EPISODE_LENGTH if env.name in dmc.names() else locomotion.EPISODE_LENGTH
    episode = TrainConfig(episode_length=episode_length).episode_env_steps(own)
    if episode != own:
        kwargs["episode_length"] = episode
    return make(env.name, **kwargs)
