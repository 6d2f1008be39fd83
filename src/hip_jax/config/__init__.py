"""Frozen, validated configuration (``agent``: AgentConfig; ``run``: EnvConfig, TrainConfig,
Config; ``bundles``: the named overlays, PRESETS (agent and train side by side), BEHAVIORS and
MODELS; ``fields``: the checks of the field tables). Where the defaults come from: ``agent``'s
docstring.

A config is a hashable frozen dataclass, so it can be closed over by jitted functions. Bad values
raise ``ValueError`` on construction, before anything compiles::

    cfg = AgentConfig.preset("tiny")
    cfg = dataclasses.replace(cfg, task_source="none")   # validated again
"""

from hip_jax.config.agent import (
    ACTIVATIONS,
    ACTOR_DISTS,
    ACTOR_GRADS,
    COMPUTE_DTYPES,
    CONTEXT_PADDINGS,
    KL_LOSSES,
    LATENTS,
    NORMS,
    RETURN_NORMS,
    SCALAR_DISTS,
    TARGET_UPDATES,
    TASK_SOURCES,
    AgentConfig,
)
from hip_jax.config.bundles import (
    BEHAVIORS,
    MODELS,
    PRESETS,
    behavior_fields,
    bundle_fields,
    model_fields,
)
from hip_jax.config.fields import INT_MAX
from hip_jax.config.run import (
    DEFAULT_PERIOD,
    EVAL_TASKS,
    SCHEDULES,
    Config,
    EnvConfig,
    TrainConfig,
)

__all__ = ["ACTIVATIONS", "ACTOR_DISTS", "ACTOR_GRADS", "BEHAVIORS", "COMPUTE_DTYPES",
           "CONTEXT_PADDINGS", "DEFAULT_PERIOD", "EVAL_TASKS", "INT_MAX", "KL_LOSSES", "LATENTS",
           "MODELS", "NORMS", "PRESETS", "RETURN_NORMS", "SCALAR_DISTS", "SCHEDULES",
           "TARGET_UPDATES", "TASK_SOURCES", "AgentConfig", "Config", "EnvConfig", "TrainConfig",
           "behavior_fields", "bundle_fields", "model_fields"]
