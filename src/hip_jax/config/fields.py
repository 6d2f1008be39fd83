"""Validation shared by the config dataclasses: 32-bit integer fields and finite reals."""

from __future__ import annotations

from typing import Any

from hip_jax.checks import check_int

INT_MAX = 2**31 - 1  # counts and sizes are 32-bit integers on the device and in MuJoCo


def set_int(config: Any, name: str, low: int, allowed: str | None = None) -> None:
    """Validate the integer field ``name`` of ``config`` (``low`` to :data:`INT_MAX`) and store
    it as a Python int."""
    where = f"{type(config).__name__}.{name}"
    value = check_int(where, getattr(config, name), low, allowed)
    if value > INT_MAX:
        raise ValueError(f"{where}={value!r} is invalid: allowed at most {INT_MAX} (a 32-bit "
                         "integer)")
    object.__setattr__(config, name, value)


def is_real(value: Any) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and value == value and abs(value) != float("inf"))
