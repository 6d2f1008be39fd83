"""Frozen, validated configuration (``agent``: AgentConfig; ``run``: EnvConfig, TrainConfig,
Config; ``fields``: the shared checks).

:class:`AgentConfig` holds every hyperparameter of the agent (task inference, HiP-RSSM, behaviour
learning). Defaults follow the paper (Appendix B.3: set encoder 240 units, latent task of 20
dimensions, context of N = 20 transitions, KL balancing, target critic) and Dreamer v1 for
everything the paper leaves to it (Hafner et al. 2020, ``dreamer.py`` ``define_config``).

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
