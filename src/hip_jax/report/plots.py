"""Learning curves, per-seed summary and final-performance table of a run or a sweep.

Described in full in ``docs/design.md`` ("Curves and tables").
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import re
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from hip_jax import run_folder
from hip_jax.report import analysis

__all__ = [
    "AgentRuns",
    "common_eval_step",
    "eval_matrix",
    "final_scores",
    "find_runs",
    "make_report",
    "plot_curves",
    "read_metrics",
    "summary_rows",
    "up_to",
    "write_final_table",
    "write_summary_csv",
]

_SEED_DIR = re.compile(r"^seed_(\d+)$")
SUMMARY_COLUMNS = (
    "agent",
    "seed",
    "epochs",
    "env_steps",
    "final_eval_env_steps",
    "final_eval_return",
    "best_eval_return",
    "n_evals",
    "final_eval_return_still",
    "final_task_r2",
    "final_eval_reward_mse",
    "final_eval_action_abs",
)
# metrics of the final evaluation that the summary reports (column final_<key>)
FINAL_KEYS = ("eval_return_still", "task_r2", "eval_reward_mse", "eval_action_abs")
# the per-level metrics of the evaluation (hip_jax.runs.runner.task_level_metrics)
LEVEL_KEYS = ("eval_return", "eval_return_still", "eval_action_abs")
_LEVEL = re.compile(r"^eval_return\[(.+)\]$")


@dataclasses.dataclass(frozen=True)
class AgentRuns:
    """All seeds of one agent: ``records[seed]`` is the list of per-epoch metric dicts."""

    agent: str
    directory: str
    records: Mapping[int, list[dict]]


def read_metrics(path: str | os.PathLike) -> list[dict]:
    """The records of one ``metrics.jsonl`` (:func:`hip_jax.run_folder.read_metrics`:
    a half-written last line is skipped, a malformed line elsewhere skipped with a warning)
    that have a numeric ``env_steps``."""
    return [r for r in run_folder.read_metrics(path) if _number(r.get("env_steps")) is not None]


def _number(x) -> float | None:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        return None
    return float(x)


def find_runs(directory: str | os.PathLike) -> list[AgentRuns]:
    """Every run folder at or below ``directory`` (a folder with ``seed_<k>/metrics.jsonl``)."""
    root = os.path.abspath(os.fspath(directory))
    if not os.path.isdir(root):
        raise ValueError(f"directory {root!r} does not exist or is not a folder")
    runs = []
    for here, subdirs, _ in os.walk(root):
        subdirs.sort()
        records = {}
        for name in subdirs:
            match = _SEED_DIR.match(name)
            path = os.path.join(here, name, run_folder.METRICS)
            if match and os.path.isfile(path):
                records[int(match.group(1))] = read_metrics(path)
        if records:
            rel = os.path.relpath(here, root)
            agent = os.path.basename(root) if rel == "." else rel.replace(os.sep, "/")
            runs.append(AgentRuns(agent, here, dict(sorted(records.items()))))
            subdirs[:] = [d for d in subdirs if not _SEED_DIR.match(d)]
    return runs


def common_eval_step(runs: Sequence[AgentRuns]) -> int:
    """The largest env-step count at which every seed of every agent has evaluated: where runs
    that stopped at different points (a partial sweep, a preempted study) compare at equal
    budget."""
    steps = [set(_evals(recs)) for run in runs for recs in run.records.values()]
    shared = set.intersection(*steps) if steps else set()
    if not shared:
        raise ValueError("--at-step common: no evaluation step is shared by every seed of "
                         "every agent")
    return int(max(shared))


def up_to(runs: Sequence[AgentRuns], env_steps: int) -> list[AgentRuns]:
    """The runs cut after ``env_steps``: every record of more env steps left out, so that
    "final" means the last evaluation at or before ``env_steps``."""
    return [dataclasses.replace(run, records={
        seed: [r for r in recs if r["env_steps"] <= env_steps]
        for seed, recs in run.records.items()}) for run in runs]


def _evals(records: Sequence[dict], key: str = "eval_return") -> dict[float, float]:
    """env_steps -> ``key`` (default eval_return) of the epochs that evaluated (a repeated step
    keeps the last)."""
    out = {}
    for r in records:
        ret = _number(r.get(key))
        if ret is not None:
            out[float(r["env_steps"])] = ret
    return out


def _final(records: Sequence[dict], key: str) -> float | None:
    """``key`` at the last evaluation (None when that evaluation did not log it)."""
    last = None
    for r in records:  # the last record that evaluated
        if _number(r.get("eval_return")) is not None:
            last = r
    return None if last is None else _number(last.get(key))


def task_levels(runs: Sequence[AgentRuns]) -> list[str]:
    """The task levels that any run's evaluations report (``eval_return[LEVEL]``), in the
    order they first appear."""
    seen: dict[str, None] = {}
    for run in runs:
        for recs in run.records.values():
            for r in recs:
                for k in r:
                    m = _LEVEL.match(k)
                    if m:
                        seen.setdefault(m.group(1))
    return list(seen)


def still_reference(runs: Sequence[AgentRuns]) -> float | None:
    """The mean of every logged ``eval_return_still`` (standing still on the evaluation
    episodes); None when no run logged it."""
    values = [v for run in runs for recs in run.records.values()
              for v in _evals(recs, "eval_return_still").values()]
    return float(np.mean(values)) if values else None


def eval_matrix(run: AgentRuns) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """``(env_steps [P], returns [seeds, P], seeds)``; ``NaN`` where a seed has no evaluation."""
    per_seed = {s: _evals(r) for s, r in run.records.items()}
    steps = np.array(sorted(set().union(*[e.keys() for e in per_seed.values()])), np.float64)
    scores = np.full((len(per_seed), steps.size), np.nan)
    column = {x: j for j, x in enumerate(steps)}
    for i, evals in enumerate(per_seed.values()):
        for x, ret in evals.items():
            scores[i, column[x]] = ret
    return steps, scores, list(per_seed)


def summary_columns(runs: Sequence[AgentRuns]) -> tuple[str, ...]:
    """:data:`SUMMARY_COLUMNS` and ``final_<key>[LEVEL]`` for every task level."""
    return SUMMARY_COLUMNS + tuple(f"final_{k}[{level}]" for level in task_levels(runs)
                                   for k in LEVEL_KEYS)


def summary_rows(runs: Sequence[AgentRuns]) -> list[dict]:
    """One dict per (agent, seed) with :func:`summary_columns` (``None`` where unknown)."""
    levels = task_levels(runs)
    rows = []
    for run in runs:
        for seed, records in run.records.items():
            evals = _evals(records)
            last = max(evals) if evals else None
            rows.append(
                {
                    "agent": run.agent,
                    "seed": seed,
                    "epochs": len(records),
                    "env_steps": int(records[-1]["env_steps"]) if records else None,
                    "final_eval_env_steps": None if last is None else int(last),
                    "final_eval_return": None if last is None else evals[last],
                    "best_eval_return": max(evals.values()) if evals else None,
                    "n_evals": len(evals),
                    **{f"final_{k}": _final(records, k) for k in FINAL_KEYS},
                    **{f"final_{k}[{level}]": _final(records, f"{k}[{level}]")
                       for level in levels for k in LEVEL_KEYS},
                }
            )
    return rows


def write_summary_csv(runs: Sequence[AgentRuns], path: str | os.PathLike) -> str:
    """Write :func:`summary_rows` as CSV (empty cells where unknown); returns the path."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=summary_columns(runs))
        writer.writeheader()
        for row in summary_rows(runs):
            writer.writerow({k: "" if v is None else v for k, v in row.items()})
    return os.fspath(path)


def plot_curves(
    runs: Sequence[AgentRuns],
    path: str | os.PathLike,
    title: str | None = None,
    reps: int = 2000,
    seed: int = 0,
) -> str:
    """Evaluation return vs env steps: IQM over seeds and 95% bootstrap band per agent."""
    fig = Figure(figsize=(7.0, 4.5), dpi=120)
    ax = fig.add_subplot()
    drawn = 0
    for k, run in enumerate(runs):
        steps, scores, seeds = eval_matrix(run)
        if steps.size == 0:
            continue
        curve = analysis.learning_curve(scores, "iqm", reps=reps, seed=seed + k)
        color = f"C{k % 10}"
        label = f"{run.agent} ({len(seeds)} seed{'s' * (len(seeds) != 1)})"
        ax.plot(steps, curve.point, color=color, label=label, marker="." if steps.size < 3 else "")
        ax.fill_between(steps, curve.low, curve.high, color=color, alpha=0.2, linewidth=0)
        drawn += 1
    still = still_reference(runs)
    if drawn and still is not None:
        ax.axhline(still, color="0.4", linestyle="--", linewidth=1.0,
                   label=f"standing still ({still:.0f})")
    if drawn:
        ax.legend(loc="best", fontsize="small")
    else:
        ax.text(
            0.5, 0.5, "no evaluation returns yet", ha="center", va="center", transform=ax.transAxes
        )
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return (IQM, 95% CI)")
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    return os.fspath(path)


def final_scores(run: AgentRuns) -> tuple[np.ndarray, list[int]]:
    """Each seed's last evaluation return and its env steps (seeds without one are left out)."""
    finals = [(max(e), e[max(e)]) for e in map(_evals, run.records.values()) if e]
    return np.array([r for _, r in finals]), [int(x) for x, _ in finals]


def write_final_table(
    runs: Sequence[AgentRuns], path: str | os.PathLike, reps: int = 2000, seed: int = 0,
    at_step: int | None = None,
) -> str:
    """Markdown table of IQM / mean / median of the seeds' final evaluation returns (95% CI);
    ``at_step``: the runs were cut there (:func:`up_to`), and the table says so."""
    scores, steps = {}, {}
    for run in runs:
        s, x = final_scores(run)
        if s.size:
            scores[run.agent] = s
            lo, hi = min(x), max(x)
            steps[run.agent] = f"{lo}" if lo == hi else f"{lo}-{hi}"
    text = "# Final performance\n\n"
    if scores:
        rows = analysis.final_table(scores, reps=reps, seed=seed)
        by_agent = {run.agent: run for run in runs}
        for row in rows:
            row["Env steps"] = steps[row["agent"]]
            for key, column in (("task_r2", "task R^2"), ("eval_reward_mse", "reward MSE")):
                values = [v for v in (_final(r, key) for r in
                                      by_agent[row["agent"]].records.values()) if v is not None]
                row[column] = f"{np.mean(values):.3g}" if values else "-"
        text += (
            "Final evaluation return per seed (its last evaluation"
            + ("" if at_step is None else f" at or before {at_step} env steps") + "); "
            f"{reps} stratified bootstrap resamples. task R^2 (held out by episode) and reward "
            "MSE: means over seeds at the final evaluation.\n\n"
            + analysis.markdown_table(rows, extra_columns=("Env steps", "task R^2",
                                                           "reward MSE"))
        )
        still = still_reference(runs)
        if still is not None:
            text += (f"\nStanding still (zero actions) on the same evaluation episodes: "
                     f"{still:.1f}.\n")
        text += _level_table(runs)
    else:
        text += "No evaluation returns yet.\n"
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)
    return os.fspath(path)


def _level_table(runs: Sequence[AgentRuns]) -> str:
    """Markdown: the final return and mean |action| per task level (mean over seeds [min,
    max]), and standing still on each level; empty without task levels."""
    levels = task_levels(runs)
    if not levels:
        return ""

    def finals(run, key):
        return [v for v in (_final(r, key) for r in run.records.values()) if v is not None]

    head = "| agent | " + " | ".join(levels) + " |\n|---|" + "---|" * len(levels) + "\n"
    rows = ""
    for run in runs:
        cells = []
        for level in levels:
            ret = finals(run, f"eval_return[{level}]")
            act = finals(run, f"eval_action_abs[{level}]")
            if not ret:
                cells.append("-")
                continue
            cell = f"{np.mean(ret):.1f} [{min(ret):.0f}, {max(ret):.0f}]"
            cells.append(cell + (f", abs(a) {np.mean(act):.2f}" if act else ""))
        rows += f"| {run.agent} | " + " | ".join(cells) + " |\n"
    still = []
    for level in levels:
        v = [x for run in runs for x in finals(run, f"eval_return_still[{level}]")]
        still.append(f"{np.mean(v):.1f}" if v else "-")
    rows += "| standing still | " + " | ".join(still) + " |\n"
    return ("\n## Final return per task level\n\nMean over seeds of the final evaluation's "
            "episodes of each level [lowest, highest seed], and the policy's mean |action| "
            "there.\n\n" + head + rows)


def make_report(
    directory: str | os.PathLike,
    out: str | os.PathLike | None = None,
    reps: int = 2000,
    seed: int = 0,
    title: str | None = None,
    at_step: int | str | None = None,
) -> dict[str, str]:
    """Write curves PNG (``out``, default ``directory/curves.png``), ``summary.csv`` and
    ``final_table.md`` (next to the PNG). Returns their paths by name.

    ``at_step``: report the runs as they were at that many env steps (an int), or at the
    largest evaluation step that every seed of every agent reached (``"common"``); default:
    each seed's last evaluation."""
    runs = find_runs(directory)
    if not runs:
        raise ValueError(f"no seed_<k>/metrics.jsonl found under {os.fspath(directory)!r}")
    if at_step == "common":
        at_step = common_eval_step(runs)
    if at_step is not None:
        if isinstance(at_step, bool) or not isinstance(at_step, int) or at_step < 1:
            raise ValueError(f"--at-step {at_step!r} is invalid: allowed an integer >= 1 or "
                             "'common'")
        runs = up_to(runs, at_step)
        if not any(_evals(recs) for run in runs for recs in run.records.values()):
            raise ValueError(f"--at-step {at_step}: no evaluation at or before it")
        title = (title if title is not None else os.path.basename(os.path.abspath(directory))
                 ) + f" (at {at_step} env steps)"
    out = os.fspath(out) if out is not None else os.path.join(directory, "curves.png")
    folder = os.path.dirname(os.path.abspath(out))
    os.makedirs(folder, exist_ok=True)
    title = title if title is not None else os.path.basename(os.path.abspath(directory))
    return {
        "curves": plot_curves(runs, out, title=title, reps=reps, seed=seed),
        "summary": write_summary_csv(runs, os.path.join(folder, "summary.csv")),
        "table": write_final_table(runs, os.path.join(folder, "final_table.md"), reps, seed,
                                   at_step),
    }
