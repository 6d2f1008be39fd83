"""Validation shared by the config dataclasses: 32-bit integer fields, finite reals, and the
checks of the field tables that drive each config's ``__post_init__``."""

from __future__ import annotations

from collections.abc import Callable, Sequence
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


# ------------------------------------------------------------------ table-driven validation
# A check takes (config, field name) and raises the ValueError that names the field; a config's
# ``__post_init__`` runs its table of (check, field names) rows in order.
Check = Callable[[Any, str], None]


def fail(config: Any, name: str, allowed: str) -> None:
    raise ValueError(f"{type(config).__name__}.{name}={getattr(config, name)!r} is invalid: "
                     f"allowed {allowed}")


def one_of(allowed: tuple) -> Check:
    def check(config: Any, name: str) -> None:
        if getattr(config, name) not in allowed:
            fail(config, name, f"one of {allowed}")
    return check


def integer(low: int, allowed: str | None = None) -> Check:
    return lambda config, name: set_int(config, name, low, allowed)


def boolean(config: Any, name: str) -> None:
    if not isinstance(getattr(config, name), bool):
        fail(config, name, "true or false")


def real(allowed: str, ok: Callable[[float], bool] = lambda v: True) -> Check:
    def check(config: Any, name: str) -> None:
        value = getattr(config, name)
        if not is_real(value) or not ok(value):
            fail(config, name, allowed)
    return check


POSITIVE = real("a finite number > 0", lambda v: v > 0)
NON_NEGATIVE = real("a finite number >= 0", lambda v: v >= 0)
FINITE = real("a finite number")
UNIT_OPEN_LOW = real("a number in (0, 1]", lambda v: 0 < v <= 1)
UNIT_OPEN_HIGH = real("a number in [0, 1)", lambda v: 0 <= v < 1)
UNIT = real("a number in [0, 1]", lambda v: 0 <= v <= 1)


def validate(config: Any, table: Sequence[tuple[Check, tuple[str, ...]]]) -> None:
    for check, names in table:
        for name in names:
            check(config, name)
