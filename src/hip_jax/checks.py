"""The one integer validator of hip_jax: every count, size and period a user or caller gives
(configs, environments, replay, checkpoints, statistics) is checked here, with one wording::

    EnvConfig.period=0 is invalid: allowed an integer >= 1
"""

from __future__ import annotations

import numbers
from typing import Any


def check_int(name: str, value: Any, low: int = 1, allowed: str | None = None) -> int:
    """``int(value)`` if ``value`` is an integer (Python or NumPy, not a bool) ``>= low``, else
    ``ValueError`` naming ``name``; ``allowed`` replaces the ``an integer >= low`` of the
    message."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ValueError(f"{name}={value!r} is invalid: allowed "
                         f"{allowed or f'an integer >= {low}'}")
    return int(value)
