"""The experiment registry: every experiment of the paper by name, presets and overrides.

The entries live in TOML files that ship inside this package (``hip_jax/experiments/*.toml``, read
with :mod:`importlib.resources`, so an installed wheel has them), or in the folder named by
``$HIP_JAX_EXPERIMENTS``, which replaces them; each fixes the environment, its non-stationarity,
the budget and the agent hyperparameters the paper gives. :func:`build` turns (experiment, agent,
preset, overrides) into a validated :class:`~hip_jax.config.Config`; every failure is a
``ValueError`` that names the bad value and lists what is allowed, raised before anything
compiles.

Agents (paper section 4): ``hip`` (HiP-Dreamer, ``task_source="inferred"``), ``vanilla`` (Dreamer,
``"none"``), ``oracle`` (the true task vector, ``"oracle"``).

Presets: ``paper`` (the entry as the paper runs it), ``smoke`` (small networks and budget: a few
minutes on two CPU cores, the return visibly rising), ``tiny`` (the smallest shapes, for tests).
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib.resources
import os
from functools import cache
from pathlib import Path
from typing import Any

import tomllib

from hip_jax.config import PRESETS as PRESET_OVERLAYS
from hip_jax.config import (
    AgentConfig,
    Config,
    EnvConfig,
    TrainConfig,
    behavior_fields,
    bundle_fields,
    model_fields,
)

AGENTS = {"hip": "inferred", "vanilla": "none", "oracle": "oracle"}
PRESETS = tuple(PRESET_OVERLAYS)  # hip_jax.config.bundles: agent and train overlays
_ENTRY_KEYS = {"description", "paper", "env", "perturbations", "schedule", "period", "ranges",
               "levels", "env_steps", "action_repeat", "agent", "train", "agents"}

@dataclasses.dataclass(frozen=True)
class Experiment:
    name: str
    description: str
    paper: str
    config: Config
    agents: tuple[str, ...] = tuple(AGENTS)


def experiments_dir() -> Path:
    env = os.environ.get("HIP_JAX_EXPERIMENTS")
    if env:
        return Path(env)
    # the package's own folder: a real directory for an editable install and for a wheel
    # installed by pip (the registry is not read from a zip import)
    return Path(str(importlib.resources.files(__name__)))


@cache
def _load(directory: str) -> dict[str, Experiment]:
    folder = Path(directory)
    files = sorted(folder.glob("*.toml"))
    if not files:
        raise ValueError(f"no experiment files (*.toml) in {folder}: set HIP_JAX_EXPERIMENTS to a "
                         "folder of registry files, or reinstall hip_jax (its wheel ships "
                         "hip_jax/experiments/*.toml)")
    registry: dict[str, Experiment] = {}
    for path in files:
        with open(path, "rb") as f:
            table = tomllib.load(f)
        for name, entry in table.items():
            if name in registry:
                raise ValueError(f"experiment {name!r} defined twice ({path.name})")
            registry[name] = _entry(name, entry, path.name)
    return registry


def _entry(name: str, entry: dict, source: str) -> Experiment:
    unknown = sorted(set(entry) - _ENTRY_KEYS)
    if unknown:
        raise ValueError(f"experiment {name!r} in {source}: unknown key(s) {unknown}: allowed "
                         f"{sorted(_ENTRY_KEYS)}")
    env = EnvConfig(name=entry["env"], perturbations=tuple(entry.get("perturbations", ())),
                    schedule=entry.get("schedule", "none"), period=entry.get("period", 200),
                    ranges=tuple((k, tuple(v)) for k, v in entry.get("ranges", {}).items()),
                    levels=entry.get("levels", 0),
                    action_repeat=entry.get("action_repeat", 2))
    train = TrainConfig(**{"env_steps": entry.get("env_steps", 1_000_000),
                           **entry.get("train", {})})
    agent_entry = entry.get("agent", {})
    agent = AgentConfig(**bundle_fields(agent_entry))
    agents = tuple(entry.get("agents", AGENTS))
    bad = [a for a in agents if a not in AGENTS]
    if bad:
        raise ValueError(f"experiment {name!r}: unknown agent(s) {bad}: allowed {list(AGENTS)}")
    return Experiment(name, entry.get("description", ""), entry.get("paper", ""),
                      Config(env=env, agent=agent, train=train, name=name), agents)


def registry() -> dict[str, Experiment]:
    return _load(str(experiments_dir()))


def names() -> list[str]:
    return list(registry())


def get(name: str) -> Experiment:
    reg = registry()
    if name not in reg:
        close = difflib.get_close_matches(name, reg, n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ValueError(f"unknown experiment {name!r}{hint}: allowed {sorted(reg)}")
    return reg[name]


def _choice(kind: str, value: str, allowed) -> None:
    if value not in allowed:
        raise ValueError(f"unknown {kind} {value!r}: allowed {list(allowed)}")


def build(experiment: str, agent: str = "hip", preset: str = "paper",
          overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """The config of one run: an experiment entry, an agent, a size preset, then overrides."""
    _choice("agent", agent, AGENTS)
    _choice("preset", preset, PRESETS)
    base = get(experiment).config
    agent_fields = {f.name: getattr(base.agent, f.name) for f in dataclasses.fields(AgentConfig)}
    default = AgentConfig()
    changed = {k: v for k, v in agent_fields.items() if v != getattr(default, k)}
    agent_cfg = AgentConfig.preset(preset, **{**changed, "task_source": AGENTS[agent]})
    train = dataclasses.replace(base.train, **PRESET_OVERLAYS[preset]["train"])
    config = dataclasses.replace(base, agent=agent_cfg, train=train)
    return apply_overrides(config, overrides)


# ---------------------------------------------------------------------------------- overrides
_SECTIONS = {"env": EnvConfig, "agent": AgentConfig, "train": TrainConfig}


def _fields(section: str) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(_SECTIONS[section])}


def resolve_field(key: str) -> tuple[str, str]:
    """``(section, field)`` of an override key (``period`` -> ``("env", "period")``), with the
    command line's ``ValueError`` for an unknown or ambiguous key."""
    return _resolve(key)


def _resolve(key: str) -> tuple[str, str]:
    if "." in key:
        section, field = key.split(".", 1)
        if section not in _SECTIONS:
            raise ValueError(f"unknown config section {section!r} in {key!r}: allowed "
                             f"{list(_SECTIONS)}")
        if field not in _fields(section):
            raise ValueError(f"unknown field {key!r}: allowed "
                             f"{[f'{section}.{f}' for f in _fields(section)]}")
        return section, field
    owners = [s for s in _SECTIONS if key in _fields(s)]
    if len(owners) == 1:
        return owners[0], key
    if owners:
        raise ValueError(f"field {key!r} is ambiguous: write one of "
                         f"{[f'{s}.{key}' for s in owners]}")
    every = [f"{s}.{f}" for s in _SECTIONS for f in _fields(s)]
    close = difflib.get_close_matches(key, [e.split('.', 1)[1] for e in every], n=3)
    hint = f" (did you mean {', '.join(close)}?)" if close else ""
    raise ValueError(f"unknown config field {key!r}{hint}: allowed {every}")


def _parse(section: str, field: str, text: str, current: Any) -> Any:
    where = f"{section}.{field}={text!r}"
    if field == "ranges":  # family:low:high,family:low:high
        try:
            items = []
            for part in filter(None, text.split(",")):
                family, low, high = part.split(":")
                items.append((family, (float(low), float(high))))
            return tuple(items)
        except ValueError:
            raise ValueError(f"{where} is invalid: allowed family:low:high[,family:low:high...]"
                             ) from None
    if isinstance(current, bool):
        lowered = text.lower()
        if lowered in ("1", "true", "yes", "on"):
            return True
        if lowered in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{where} is invalid: allowed true or false")
    if isinstance(current, int):
        try:
            return int(text.replace("_", ""))
        except ValueError:
            raise ValueError(f"{where} is invalid: allowed an integer") from None
    if isinstance(current, float):
        try:
            return float(text)
        except ValueError:
            raise ValueError(f"{where} is invalid: allowed a number") from None
    if isinstance(current, tuple):
        return tuple(p for p in text.replace("+", ",").split(",") if p)
    return text


def apply_overrides(config: Config, overrides) -> Config:
    """``key=value`` strings (``agent.model_lr=3e-4``, ``period=100``) applied in order
    (``agent.behavior=NAME`` and ``agent.model=NAME`` set every field of that bundle, so later
    overrides refine it)."""
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} is invalid: allowed key=value "
                             "(for example agent.model_lr=3e-4)")
        key, text = item.split("=", 1)
        section, field = _resolve(key.strip())
        sub = getattr(config, section)
        value = _parse(section, field, text.strip(), getattr(sub, field))
        # a bundle sets its fields (AgentConfig.behavior, AgentConfig.model); later overrides win
        bundles = {"behavior": behavior_fields, "model": model_fields}
        fields = bundles[field](value) if section == "agent" and field in bundles else {}
        sub = dataclasses.replace(sub, **{**fields, field: value})
        config = dataclasses.replace(config, **{section: sub})
    return config
