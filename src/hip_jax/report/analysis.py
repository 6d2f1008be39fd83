"""Aggregate statistics over seeds, with stratified bootstrap confidence intervals.

Described in full in ``docs/design.md`` ("Statistics over seeds").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import scipy.stats

from hip_jax.checks import check_int

__all__ = [
    "STATISTICS",
    "Curve",
    "Interval",
    "bootstrap_ci",
    "final_table",
    "interval_estimate",
    "iqm",
    "learning_curve",
    "markdown_table",
    "mean",
    "median",
]

Statistic = str | Callable[[np.ndarray], float]
Seed = int | np.random.Generator | None

# Vectorised forms: reduce the last axis (the flattened seeds x tasks of one resample).
_VECTORISED: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "iqm": lambda x: scipy.stats.trim_mean(x, 0.25, axis=-1),
    "mean": lambda x: np.mean(x, axis=-1),
    "median": lambda x: np.median(x, axis=-1),
}
STATISTICS: tuple[str, ...] = tuple(_VECTORISED)


@dataclasses.dataclass(frozen=True)
class Interval:
    """A point estimate with its bootstrap confidence interval ``[low, high]``."""

    point: float
    low: float
    high: float


@dataclasses.dataclass(frozen=True)
class Curve:
    """Per-point statistic of a learning curve and its CI band; ``n_seeds`` seeds at each point."""

    point: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n_seeds: np.ndarray


def _as_scores(scores, allow_nan: bool = False) -> np.ndarray:
    x = np.asarray(scores, dtype=np.float64)
    if x.ndim not in (1, 2) or x.size == 0:
        raise ValueError(
            f"scores of shape {x.shape}; allowed: a non-empty [seeds] or [seeds, tasks] array"
        )
    if not allow_nan and not np.all(np.isfinite(x)):
        raise ValueError(f"scores contain non-finite values: {x[~np.isfinite(x)][:5]}")
    return x


def _statistic(statistic: Statistic) -> Callable[[np.ndarray], np.ndarray]:
    """A function mapping resamples ``[..., seeds, tasks]`` to the statistic ``[...]``."""
    if callable(statistic):

        def apply(x: np.ndarray) -> np.ndarray:
            flat = x.reshape((-1,) + x.shape[-2:])
            out = np.array([float(statistic(s[:, 0] if s.shape[1] == 1 else s)) for s in flat])
            return out.reshape(x.shape[:-2])

        return apply
    if statistic not in _VECTORISED:
        raise ValueError(f"statistic={statistic!r}; allowed: {list(STATISTICS)} or a callable")
    fn = _VECTORISED[statistic]
    return lambda x: fn(x.reshape(x.shape[:-2] + (-1,)))


def _check(reps: int, confidence: float) -> None:
    check_int("reps", reps)
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence={confidence!r}; allowed: a float in (0, 1)")


def iqm(scores) -> float:
    """Interquartile mean, ``scipy.stats.trim_mean(scores.ravel(), 0.25)`` (rliable's IQM)."""
    return float(_VECTORISED["iqm"](_as_scores(scores).ravel()))


def mean(scores) -> float:
    """Mean of all scores."""
    return float(np.mean(_as_scores(scores)))


def median(scores) -> float:
    """Median of all scores."""
    return float(np.median(_as_scores(scores)))


def _stratified_resamples(x: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """``[reps, seeds, tasks]``: every task's seeds drawn with replacement, independently."""
    x2 = x[:, None] if x.ndim == 1 else x
    n, tasks = x2.shape
    idx = rng.integers(0, n, size=(reps, n, tasks))
    return np.take_along_axis(np.broadcast_to(x2, (reps, n, tasks)), idx, axis=1)


def bootstrap_ci(
    scores,
    statistic: Statistic = "iqm",
    reps: int = 2000,
    confidence: float = 0.95,
    seed: Seed = 0,
) -> tuple[float, float]:
    """Stratified bootstrap percentile confidence interval ``(low, high)`` of ``statistic``."""
    x = _as_scores(scores)
    _check(reps, confidence)
    fn = _statistic(statistic)
    rng = np.random.default_rng(seed)
    stats = fn(_stratified_resamples(x, int(reps), rng))
    alpha = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(stats, [alpha, 100.0 - alpha])
    return float(low), float(high)


def interval_estimate(
    scores,
    statistic: Statistic = "iqm",
    reps: int = 2000,
    confidence: float = 0.95,
    seed: Seed = 0,
) -> Interval:
    """Point estimate of ``statistic`` on ``scores`` with its bootstrap CI."""
    x = _as_scores(scores)
    fn = _statistic(statistic)
    point = float(fn(x[:, None] if x.ndim == 1 else x))
    low, high = bootstrap_ci(x, statistic, reps, confidence, seed)
    return Interval(point, low, high)


def learning_curve(
    scores,
    statistic: Statistic = "iqm",
    reps: int = 2000,
    confidence: float = 0.95,
    seed: Seed = 0,
) -> Curve:
    """Statistic over seeds at every point of ``scores [seeds, points]``, with a CI band.

    ``NaN`` marks a seed without a value at a point (runs of different lengths): each point uses
    the seeds it has; a point no seed reaches is ``NaN`` with ``n_seeds == 0``. Every point is
    bootstrapped on its own (independent resamples).
    """
    x = _as_scores(scores, allow_nan=True)
    if x.ndim != 2:
        raise ValueError(f"scores of shape {x.shape}; allowed: [seeds, points]")
    if np.any(np.isinf(x)):
        raise ValueError("scores contain infinite values; use NaN for missing points")
    _check(reps, confidence)
    rng = np.random.default_rng(seed)
    n_points = x.shape[1]
    point, low, high = (np.full(n_points, np.nan) for _ in range(3))
    n_seeds = np.sum(~np.isnan(x), axis=0)
    for j in range(n_points):
        column = x[~np.isnan(x[:, j]), j]
        if column.size == 0:
            continue
        est = interval_estimate(column, statistic, reps, confidence, rng)
        point[j], low[j], high[j] = est.point, est.low, est.high
    return Curve(point=point, low=low, high=high, n_seeds=n_seeds)


def final_table(
    scores_by_agent: Mapping[str, Sequence[float] | np.ndarray],
    statistics: Sequence[str] = STATISTICS,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: Seed = 0,
) -> list[dict]:
    """One row per agent: ``agent``, ``n_seeds`` and for every statistic ``s`` the keys ``s``,
    ``s_low``, ``s_high`` (point estimate and bootstrap CI over that agent's seeds).

    ``scores_by_agent`` maps agent name to its final scores ``[seeds]`` (or ``[seeds, tasks]``).
    One generator built from ``seed`` is used for all agents in the mapping's order.
    """
    if not scores_by_agent:
        raise ValueError("scores_by_agent is empty; allowed: a dict agent -> scores[seeds]")
    for s in statistics:
        _statistic(s)
    _check(reps, confidence)
    rng = np.random.default_rng(seed)
    rows = []
    for agent, scores in scores_by_agent.items():
        x = _as_scores(scores)
        row: dict = {"agent": str(agent), "n_seeds": int(x.shape[0])}
        for s in statistics:
            est = interval_estimate(x, s, reps, confidence, rng)
            row[s], row[f"{s}_low"], row[f"{s}_high"] = est.point, est.low, est.high
        rows.append(row)
    return rows


def markdown_table(
    rows: Sequence[Mapping],
    statistics: Sequence[str] = STATISTICS,
    precision: int = 1,
    extra_columns: Sequence[str] = (),
    confidence: float = 0.95,
) -> str:
    """A GitHub markdown table of :func:`final_table` rows: ``value [low, high]`` per statistic.

    ``extra_columns`` are further keys of the rows shown after the seed count; ``confidence`` only
    labels the header (it must be the level the rows were computed with).
    """
    names = {"iqm": "IQM", "mean": "Mean", "median": "Median"}
    level = f"{100 * confidence:g}% CI"
    header = ["Agent", "Seeds", *extra_columns] + [
        f"{names.get(s, s)} [{level}]" for s in statistics
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [str(row["agent"]), str(row["n_seeds"])] + [str(row[c]) for c in extra_columns]
        for s in statistics:
            v, lo, hi = row[s], row[f"{s}_low"], row[f"{s}_high"]
            cells.append(f"{v:.{precision}f} [{lo:.{precision}f}, {hi:.{precision}f}]")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
