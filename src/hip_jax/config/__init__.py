"""Frozen, validated configuration (``agent``: AgentConfig; ``run``: EnvConfig, TrainConfig,
Config; ``fields``: the shared checks). Where the defaults come from: ``agent``'s docstring.

A config is a hashable frozen dataclass, so it can be closed over by jitted functions. Bad values
raise ``ValueError`` on construction, before anything compiles::

    cfg = AgentConfig.preset("tiny")
    cfg = dataclasses.replace(cfg, task_source="none")   # validated again
"""

from hip_jax.config.agent import (
    ACTOR_DISTS,
    ACTOR_GRADS,
    BEHAVIORS,
    COMPUTE_DTYPES,
    CONTEXT_PADDINGS,
    PRESETS,
    RETURN_NORMS,
    TARGET_UPDATES,
    TASK_SOURCES,
    AgentConfig,
    behavior_fields,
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

__all__ = ["ACTOR_DISTS", "ACTOR_GRADS", "BEHAVIORS", "COMPUTE_DTYPES", "CONTEXT_PADDINGS",
           "DEFAULT_PERIOD", "EVAL_TASKS", "INT_MAX", "PRESETS", "RETURN_NORMS", "SCHEDULES",
           "TARGET_UPDATES", "TASK_SOURCES", "AgentConfig", "Config", "EnvConfig", "TrainConfig",
           "behavior_fields"]
