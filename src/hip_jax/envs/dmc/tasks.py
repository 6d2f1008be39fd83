"""Rewards of the DMC tasks: dm_control's standard ones and TD-MPC2's custom ones, in JAX.

The paper's DMC multi-task benchmarks (Appendix C.2, Table "Multi-task benchmarks") use the
pre-defined tasks of TD-MPC2 (Hansen et al. 2024, ``tdmpc2/envs/tasks/``) next to dm_control's own
(Tassa et al. 2018). Every reward here is a pure function of a dict of *features*: the few physics
quantities a reward reads (heights, speeds, ...), extracted from an ``mjx.Data`` by
:mod:`hip_jax.envs.dmc.domains`. The formulas are written after the public definitions, not copied;
``tests/test_dmc.py`` checks them against dm_control and against an independent float64 NumPy
evaluation on dm_control's physics.

Feature names per domain:
  cheetah: ``speed`` (torso subtree linear velocity x, dm_control's ``speed()``), ``z_torso``,
    ``z_bfoot``, ``z_ffoot`` (body heights), ``angmom`` (torso subtree angular momentum about y).
  walker: ``height`` (torso z), ``upright`` (torso xmat zz), ``hvel`` (torso subtree linear
    velocity x), ``z_lfoot``, ``z_rfoot``, ``z_lthigh``, ``z_rthigh``.
  ball_in_cup: ``ball_to_target`` ([x, z] target site minus ball), ``in_target`` (0/1),
    ``ball_vel`` ([qvel ball_x, qvel ball_z]).
  pendulum: ``vertical`` (pole xmat zz), ``angvel`` (hinge qvel).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax.numpy as jnp

_SIGMOIDS = (
    "gaussian",
    "hyperbolic",
    "long_tail",
    "reciprocal",
    "cosine",
    "linear",
    "quadratic",
    "tanh_squared",
)
_INF = float("inf")


def _sigmoid(d, value_at_1: float, sigmoid: str):
    """dm_control's ``rewards._sigmoids``: 1 at ``d == 0``, ``value_at_1`` at ``d == 1``."""
    if sigmoid == "gaussian":
        scale = math.sqrt(-2.0 * math.log(value_at_1))
        return jnp.exp(-0.5 * (d * scale) ** 2)
    if sigmoid == "hyperbolic":
        return 1.0 / jnp.cosh(d * math.acosh(1.0 / value_at_1))
    if sigmoid == "long_tail":
        return 1.0 / ((d * math.sqrt(1.0 / value_at_1 - 1.0)) ** 2 + 1.0)
    if sigmoid == "reciprocal":
        return 1.0 / (jnp.abs(d) * (1.0 / value_at_1 - 1.0) + 1.0)
    if sigmoid == "cosine":
        x = d * (math.acos(2.0 * value_at_1 - 1.0) / math.pi)
        return jnp.where(jnp.abs(x) < 1.0, (1.0 + jnp.cos(jnp.pi * x)) / 2.0, 0.0)
    if sigmoid == "linear":
        x = d * (1.0 - value_at_1)
        return jnp.where(jnp.abs(x) < 1.0, 1.0 - x, 0.0)
    if sigmoid == "quadratic":
        x = d * math.sqrt(1.0 - value_at_1)
        return jnp.where(jnp.abs(x) < 1.0, 1.0 - x**2, 0.0)
    # tanh_squared
    return 1.0 - jnp.tanh(d * math.atanh(math.sqrt(1.0 - value_at_1))) ** 2


def tolerance(
    x,
    bounds: tuple[float, float] = (0.0, 0.0),
    margin: float = 0.0,
    sigmoid: str = "gaussian",
    value_at_margin: float = 0.1,
):
    """dm_control's smooth indicator ``rewards.tolerance``, in JAX (same arguments, same checks).

    1 inside the inclusive ``bounds``; outside, ``sigmoid(distance / margin)`` falling to
    ``value_at_margin`` at one margin from the nearest bound; a hard indicator when ``margin == 0``.
    ``bounds``, ``margin``, ``sigmoid`` and ``value_at_margin`` are static Python values.
    """
    lower, upper = (float(b) for b in bounds)
    if lower > upper:
        raise ValueError(f"tolerance: lower bound {lower} must be <= upper bound {upper}.")
    if margin < 0:
        raise ValueError(f"tolerance: margin must be non-negative, got {margin}.")
    if sigmoid not in _SIGMOIDS:
        raise ValueError(f"tolerance: unknown sigmoid {sigmoid!r}; allowed: {_SIGMOIDS}.")
    if margin > 0:
        if sigmoid in ("cosine", "linear", "quadratic"):
            if not 0.0 <= value_at_margin < 1.0:
                raise ValueError(
                    f"tolerance: value_at_margin must be in [0, 1) for sigmoid {sigmoid!r}, "
                    f"got {value_at_margin}."
                )
        elif not 0.0 < value_at_margin < 1.0:
            raise ValueError(
                f"tolerance: value_at_margin must be in (0, 1) for sigmoid {sigmoid!r}, "
                f"got {value_at_margin}."
            )
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.float32)
    in_bounds = (lower <= x) & (x <= upper)
    if margin == 0:
        return jnp.where(in_bounds, 1.0, 0.0).astype(x.dtype)
    # Outside the bounds exactly one of the two differences is positive: the distance.
    d = jnp.maximum(lower - x, x - upper) / margin
    d = jnp.where(in_bounds, 0.0, d)  # keep the unused branch finite
    return jnp.where(in_bounds, 1.0, _sigmoid(d, value_at_margin, sigmoid)).astype(x.dtype)


def _lin(x, bounds, margin, value_at_margin=0.0):
    return tolerance(x, bounds, margin, "linear", value_at_margin)


# --------------------------------------------------------------------------------------------
# Cheetah. dm_control: run. TD-MPC2 (CustomCheetah): the rest. Jump/lie heights 1.2 / 0.25,
# spin (angular momentum) target 8; move speeds are fractions of dm_control's _RUN_SPEED = 10.
_CH_JUMP, _CH_LIE, _CH_SPIN, _CH_RUN = 1.2, 0.25, 8.0, 10.0


def _cheetah_run(f):
    return _lin(f["speed"], (_CH_RUN, _INF), _CH_RUN)


def _cheetah_run_backwards(f, speed=0.8 * _CH_RUN):
    return _lin(f["speed"], (-_INF, -speed), speed)


def _cheetah_stand(f, foot, speed=0.5):
    """``foot`` is the foot that is *not* on the ground."""
    height = tolerance((f["z_torso"] + f[foot]) / 2, (_CH_JUMP, _INF), _CH_JUMP / 2)
    still = _lin(f["speed"], (-speed, speed), speed)
    return (5 * height + still) / 6


def _cheetah_up(f, foot):
    torso_up = tolerance(f["z_torso"], (_CH_JUMP, _INF), _CH_JUMP / 2)
    foot_up = tolerance(f[foot], (_CH_JUMP, _INF), _CH_JUMP / 2)
    return (3 * foot_up + 2 * torso_up) / 5


def _cheetah_run_one_foot(f, foot, speed=0.6 * _CH_RUN):
    return _cheetah_up(f, foot) * (5 * _lin(f["speed"], (speed, _INF), speed) + 1) / 6


def _cheetah_lie_down(f):
    torso_down = _lin(f["z_torso"], (-_INF, _CH_LIE), _CH_LIE)
    feet_down = _lin((f["z_ffoot"] + f["z_bfoot"]) / 2, (-_INF, _CH_LIE), _CH_LIE)
    return (3 * torso_down + feet_down) / 4


def _cheetah_legs_up(f):
    torso_down = tolerance(f["z_torso"], (-_INF, _CH_LIE), _CH_LIE / 2)
    # TD-MPC2 builds legs-up with move_speed 0, so its "run one foot" term is the pose term alone.
    return (5 * torso_down + _cheetah_up(f, "z_bfoot")) / 6


def _cheetah_flip(f, sign, speed):
    spin = _lin(sign * f["angmom"], (_CH_SPIN, _INF), _CH_SPIN)
    run = _lin(sign * f["speed"], (speed, _INF), speed)
    return (2 * spin + run) / 3


# --------------------------------------------------------------------------------------------
# Walker. dm_control (PlanarWalker): stand, walk, run (_STAND_HEIGHT 1.2, speeds 1 and 8).
# TD-MPC2: BackwardsPlanarWalker (walk/run-backwards) and YogaPlanarWalker (the rest; stand
# height 1.0, lie-down height 0.08, legs-up height 1.1; flip speed 0.75 * 8 = 6).
_WK_STAND, _WK_WALK, _WK_RUN = 1.2, 1.0, 8.0
_YOGA_STAND, _YOGA_LIE, _YOGA_LEGS = 1.0, 0.08, 1.1


def _walker_stand_term(f):
    standing = tolerance(f["height"], (_WK_STAND, _INF), _WK_STAND / 2)
    return (3 * standing + (1 + f["upright"]) / 2) / 4


def _walker_move(f, speed):
    """dm_control PlanarWalker (speed > 0), TD-MPC2 BackwardsPlanarWalker (speed < 0)."""
    stand = _walker_stand_term(f)
    if speed == 0:
        return stand
    bounds = (speed, _INF) if speed > 0 else (-_INF, speed)
    move = _lin(f["hvel"], bounds, abs(speed) / 2, 0.5)
    return stand * (5 * move + 1) / 6


def _walker_arabesque(f):
    standing = tolerance(f["height"], (_YOGA_STAND, _INF), _YOGA_STAND / 2)
    left_down = tolerance(f["z_lfoot"], (-_INF, _YOGA_LIE), _YOGA_STAND / 2)
    right_up = tolerance(f["z_rfoot"], (_YOGA_STAND, _INF), _YOGA_STAND / 2)
    return (3 * standing + left_down + right_up + (1 - f["upright"]) / 2) / 6


def _walker_down_terms(f):
    torso_down = tolerance(f["height"], (-_INF, _YOGA_LIE), _YOGA_LIE / 2)
    thigh = (f["z_lthigh"] + f["z_rthigh"]) / 2
    thigh_down = tolerance(thigh, (-_INF, _YOGA_LIE), _YOGA_LIE / 2)
    return torso_down, thigh_down, (1 - f["upright"]) / 2


def _walker_lie_down(f):
    torso_down, thigh_down, upside = _walker_down_terms(f)
    return (3 * torso_down + thigh_down + upside) / 5


def _walker_legs_high(f):
    feet = (f["z_lfoot"] + f["z_rfoot"]) / 2
    return tolerance(feet, (_YOGA_LEGS, _INF), _YOGA_LEGS / 2)


def _walker_legs_up(f):
    torso_down, thigh_down, upside = _walker_down_terms(f)
    return (3 * torso_down + 2 * _walker_legs_high(f) + thigh_down + upside) / 7


def _walker_flip(f, speed):
    """TD-MPC2's YogaPlanarWalker "flip": headstand (speed 0), flip (6), backflip (-6)."""
    thigh = (f["z_lthigh"] + f["z_rthigh"]) / 2
    thigh_up = tolerance(thigh, (_YOGA_STAND, _INF), _YOGA_STAND / 2)
    upside_down = (3 * _walker_legs_high(f) + 2 * thigh_up) / 5
    if speed == 0:
        return upside_down
    bounds = (speed, _INF) if speed > 0 else (-_INF, speed)
    return upside_down * (5 * _lin(f["hvel"], bounds, abs(speed) / 2, 0.5) + 1) / 6


# --------------------------------------------------------------------------------------------
# Ball in cup. dm_control: catch (sparse in-target). TD-MPC2: spin (distance 0.5, speed 6).
def _cup_catch(f):
    return f["in_target"]


def _cup_spin(f):
    dist = jnp.linalg.norm(f["ball_to_target"])
    speed = jnp.linalg.norm(jnp.abs(f["ball_vel"]))
    dist_reward = _lin(dist, (0.5, _INF), 0.25, 0.5)
    vel_reward = _lin(speed, (6.0, _INF), 3.0, 0.5)
    return (1 - f["in_target"]) * (dist_reward + 2 * vel_reward) / 3


# --------------------------------------------------------------------------------------------
# Pendulum. dm_control: swingup (pole within 8 degrees of upright). TD-MPC2: spin (|w| >= 9).
_COSINE_BOUND = math.cos(math.radians(8.0))


def _pendulum_swingup(f):
    return tolerance(f["vertical"], (_COSINE_BOUND, 1.0))


def _pendulum_spin(f):
    return _lin(jnp.abs(f["angvel"]), (9.0, _INF), 4.5, 0.5)


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One task of a domain.

    Attributes:
      reward: features dict -> float reward in [0, 1].
      source: ``"dm_control"`` or ``"tdmpc2"`` (whose model changes then apply, see
        hip_jax.envs.dmc.domains).
      action_scale: multiplies the [-1, 1] action into ``ctrl`` (1 for every task here:
        TD-MPC2's stored walker model, ``tdmpc2/envs/tasks/walker.xml``, keeps dm_control's
        ``<motor ctrlrange="-1 1">`` and gears, so its tasks act with dm_control's torque).
      p_in_target: ball-in-cup only: probability that the reset puts the ball inside the cup
        (TD-MPC2's spin: 0.9; dm_control's catch: 0, any collision-free position).
    """

    reward: Callable
    source: str
    action_scale: float = 1.0
    p_in_target: float = 0.0


_DM, _TD = "dm_control", "tdmpc2"
_WALKER_TD = dict(source=_TD)

TASKS: dict[str, dict[str, TaskSpec]] = {
    "cheetah": {
        "run": TaskSpec(_cheetah_run, _DM),
        "run_backwards": TaskSpec(_cheetah_run_backwards, _TD),
        "stand_front": TaskSpec(lambda f: _cheetah_stand(f, "z_bfoot"), _TD),
        "stand_back": TaskSpec(lambda f: _cheetah_stand(f, "z_ffoot"), _TD),
        "jump": TaskSpec(
            lambda f: (_cheetah_stand(f, "z_bfoot") + _cheetah_stand(f, "z_ffoot")) / 2, _TD
        ),
        "run_front": TaskSpec(lambda f: _cheetah_run_one_foot(f, "z_bfoot"), _TD),
        "run_back": TaskSpec(lambda f: _cheetah_run_one_foot(f, "z_ffoot"), _TD),
        "lie_down": TaskSpec(_cheetah_lie_down, _TD),
        "legs_up": TaskSpec(_cheetah_legs_up, _TD),
        "flip": TaskSpec(lambda f: _cheetah_flip(f, 1.0, _CH_RUN), _TD),
        "flip_backwards": TaskSpec(lambda f: _cheetah_flip(f, -1.0, 0.8 * _CH_RUN), _TD),
    },
    "walker": {
        "stand": TaskSpec(lambda f: _walker_move(f, 0.0), _DM),
        "walk": TaskSpec(lambda f: _walker_move(f, _WK_WALK), _DM),
        "run": TaskSpec(lambda f: _walker_move(f, _WK_RUN), _DM),
        "walk_backwards": TaskSpec(lambda f: _walker_move(f, -_WK_WALK), **_WALKER_TD),
        "run_backwards": TaskSpec(lambda f: _walker_move(f, -_WK_RUN), **_WALKER_TD),
        "arabesque": TaskSpec(_walker_arabesque, **_WALKER_TD),
        "lie_down": TaskSpec(_walker_lie_down, **_WALKER_TD),
        "legs_up": TaskSpec(_walker_legs_up, **_WALKER_TD),
        "headstand": TaskSpec(lambda f: _walker_flip(f, 0.0), **_WALKER_TD),
        "flip": TaskSpec(lambda f: _walker_flip(f, 0.75 * _WK_RUN), **_WALKER_TD),
        "backflip": TaskSpec(lambda f: _walker_flip(f, -0.75 * _WK_RUN), **_WALKER_TD),
    },
    "ball_in_cup": {
        "catch": TaskSpec(_cup_catch, _DM),
        "spin": TaskSpec(_cup_spin, _TD, p_in_target=0.9),
    },
    "pendulum": {
        "swingup": TaskSpec(_pendulum_swingup, _DM),
        "spin": TaskSpec(_pendulum_spin, _TD),
    },
}

# Short domain prefixes of the environment names (TD-MPC2 and the paper write "cup").
PREFIX = {"cheetah": "cheetah", "walker": "walker", "ball_in_cup": "cup", "pendulum": "pendulum"}

# The paper's Table "Multi-task benchmarks" (Appendix C.2), in the table's order.
BENCHMARKS: dict[str, tuple[str, tuple[str, ...]]] = {
    "cheetah_4": ("cheetah", ("stand_front", "stand_back", "run_front", "run_back")),
    "cheetah_10": (
        "cheetah",
        (
            "run_backwards",
            "stand_front",
            "stand_back",
            "jump",
            "run_front",
            "run_back",
            "lie_down",
            "legs_up",
            "flip",
            "flip_backwards",
        ),
    ),
    "walker_4": ("walker", ("walk_backwards", "run_backwards", "walk", "run")),
    "walker_8": (
        "walker",
        (
            "walk_backwards",
            "arabesque",
            "lie_down",
            "legs_up",
            "headstand",
            "walk",
            "flip",
            "backflip",
        ),
    ),
    "cup_2": ("ball_in_cup", ("catch", "spin")),
    "pendulum_2": ("pendulum", ("swingup", "spin")),
}

# Reduced benchmarks, not in the paper, for studies on two CPU cores (experiments/studies.toml):
# two skills of opposite direction, each with a dense reward, so that an agent blind to the skill
# can at best learn one of them (or stand still) while the paper's cheetah_4 / walker_4 mix
# directions and poses.
REDUCED: dict[str, tuple[str, tuple[str, ...]]] = {
    "cheetah_2": ("cheetah", ("run", "run_backwards")),
    "walker_2": ("walker", ("walk", "walk_backwards")),
}
