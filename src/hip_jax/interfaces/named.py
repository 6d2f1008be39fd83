"""An environment by name, with the command line's overrides: what the Brax and Gymnasium
interfaces (:mod:`~hip_jax.interfaces.brax_interface`,
:mod:`~hip_jax.interfaces.gymnasium_interface`) build.

Described in full in ``docs/interfaces.md`` ("Names and overrides").
"""

from __future__ import annotations

import numbers

import jax
import jax.numpy as jnp

from hip_jax import experiments
from hip_jax.config import Config, EnvConfig
from hip_jax.envs import registry
from hip_jax.envs.base import State

OPTIONS = ("perturbations", "schedule", "period", "ranges", "levels", "solver_iterations",
           "ls_iterations", "eulerdamp", "episode_length")
_ALLOWED = {("env", k) for k in OPTIONS if k != "episode_length"} | {("train", "episode_length")}


def _base(name: str) -> Config:
    """The config that ``name`` starts from: a nominal environment or an experiment's entry."""
    if isinstance(name, str) and name in registry.names():
        return Config(env=EnvConfig(name=name), name=name)
    if not isinstance(name, str) or name not in experiments.names():
        raise ValueError(f"unknown environment or experiment {name!r}: allowed an environment "
                         f"of hip_jax.envs.names() {list(registry.names())} or an experiment "
                         f"of hip_jax.experiments.names() {sorted(experiments.names())}")
    return experiments.get(name).config


def _text(field: str, value) -> str:
    """``value`` as the command line writes it (what ``apply_overrides`` parses); a value of
    another form becomes ``str(value)``, which the parser then rejects with its message."""
    if isinstance(value, str):
        return value
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return "true" if value else "false"
    if isinstance(value, numbers.Number):
        return repr(value.item() if hasattr(value, "item") else value)
    if field == "ranges":
        try:
            items = value.items() if isinstance(value, dict) else value
            return ",".join(f"{f}:{float(lo)!r}:{float(hi)!r}" for f, (lo, hi) in items)
        except (TypeError, ValueError):
            return str(value)
    if field == "perturbations" and isinstance(value, (tuple, list)):
        if all(isinstance(v, str) for v in value):
            return ",".join(value)
    return str(value)


def config(name: str, **overrides) -> tuple[EnvConfig, int]:
    """``(EnvConfig, episode_length)`` of ``name`` with ``overrides`` applied (module docstring);
    ``episode_length`` 0 means the environment's own (1,000)."""
    cfg = _base(name)
    texts = []
    for key, value in overrides.items():
        section, field = experiments.resolve_field(key)
        if (section, field) not in _ALLOWED:
            hint = (" (action repeat belongs to the training loop's wrapper, e.g. "
                    "brax.envs.wrappers.training.wrap(env, action_repeat=...))"
                    if field == "action_repeat" else "")
            raise ValueError(f"{key}={value!r} is not an environment option{hint}: allowed "
                             f"{list(OPTIONS)}")
        texts.append(f"{section}.{field}={_text(field, value)}")
    cfg = experiments.apply_overrides(cfg, texts)
    return cfg.env, cfg.train.episode_length


def make(name: str, **overrides):
    """The native environment (``hip_jax.envs.base.Env``) of ``name`` with ``overrides``."""
    env, episode_length = config(name, **overrides)
    return registry.from_config(env, episode_length)


def observation_size(env, task_in_obs: bool) -> int:
    """Size of :func:`observation`: the environment's, plus its task vector's if appended."""
    return env.observation_size + (env.task_size if task_in_obs else 0)


def observation(state: State, task_in_obs: bool) -> jax.Array:
    """The observation an outside agent sees: ``state.obs``, followed by the oracle task vector
    ``state.info["task"]`` (the one in force from this state on) when ``task_in_obs`` (the
    model-free Oracle, as the Oracle agent's task input); leading batch axes allowed."""
    if not task_in_obs:
        return state.obs
    task = state.info["task"].astype(state.obs.dtype)
    return jnp.concatenate([state.obs, task], axis=-1)
