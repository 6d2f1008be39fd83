"""What ``python -m hip_jax.evaluate`` writes (host-side NumPy): ``evaluation.csv`` (one row per
agent, seed and episode), ``evaluation.md`` (per agent and task: the IQM over seeds, with its 95%
stratified-bootstrap CI, of each seed's mean over its episodes of that task) and
``task_response.png`` (the achieved quantity against the commanded task, one line per agent, the
paper's claim at a glance: mean x-velocity for target-velocity tasks, with the ideal line
achieved = commanded; the return otherwise, with standing still dashed).
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hip_jax.report import analysis


@dataclass(frozen=True)
class AgentEpisodes:
    """One agent's evaluation: per-episode arrays ``[S, E]`` (``returns``, ``still``,
    ``length``; ``velocity`` for locomotion; ``latent`` ``[S, E, D]`` for HiP-Dreamer), the seed
    ids, each episode's task label, and its commanded value (NaN where there is none)."""

    agent: str
    seeds: tuple[int, ...]
    labels: tuple[str, ...]
    commanded: tuple[float, ...]
    values: dict


def _tasks(run: AgentEpisodes) -> list[str]:
    return list(dict.fromkeys(run.labels))  # in order of appearance


def rows(runs: Sequence[AgentEpisodes]) -> list[dict]:
    out = []
    for run in runs:
        for s, seed in enumerate(run.seeds):
            for e, label in enumerate(run.labels):
                row = dict(agent=run.agent, seed=seed, episode=e, task=label,
                           commanded=run.commanded[e],
                           **{k: float(run.values[k][s, e]) for k in
                              ("returns", "still", "length", "velocity") if k in run.values})
                row["return_minus_still"] = row["returns"] - row["still"]
                if "latent" in run.values:
                    row["latent"] = " ".join(f"{x:.4g}" for x in run.values["latent"][s, e])
                out.append(row)
    return out


def per_seed(run: AgentEpisodes, key: str, task: str) -> np.ndarray:
    """``[S]``: each seed's mean of ``key`` over its episodes of ``task``."""
    where = np.asarray([label == task for label in run.labels])
    return np.asarray(run.values[key], np.float64)[:, where].mean(axis=1)


def _cell(scores: np.ndarray) -> str:
    est = analysis.interval_estimate(scores)
    return f"{est.point:.1f} [{est.low:.1f}, {est.high:.1f}]"


def markdown(runs: Sequence[AgentEpisodes]) -> str:
    keys = [k for k in ("velocity", "returns", "still") if k in runs[0].values]
    head = ["agent", "task", "seeds"] + [
        {"velocity": "x-velocity (m/s)", "returns": "return", "still": "standing still"}[k]
        for k in keys]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for run in runs:
        for task in _tasks(run):
            cells = [_cell(per_seed(run, k, task)) for k in keys]
            lines.append(f"| {run.agent} | {task} | {len(run.seeds)} | " + " | ".join(cells)
                         + " |")
    return ("IQM over seeds [95% stratified-bootstrap CI] of each seed's mean over its "
            "episodes of the task.\n\n" + "\n".join(lines) + "\n")


def task_response(runs: Sequence[AgentEpisodes], path: str | os.PathLike,
                  title: str = "") -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    velocity = "velocity" in runs[0].values and np.isfinite(runs[0].commanded).all()
    key = "velocity" if velocity else "returns"
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    tasks = _tasks(runs[0])
    numeric = np.isfinite(runs[0].commanded).all()
    x = (np.asarray([runs[0].commanded[runs[0].labels.index(t)] for t in tasks]) if numeric
         else np.arange(len(tasks), dtype=float))
    for run in runs:
        est = [analysis.interval_estimate(per_seed(run, key, t)) for t in _tasks(run)]
        mid = np.asarray([e.point for e in est])
        ax.plot(x, mid, marker="o", label=run.agent)
        ax.fill_between(x, [e.low for e in est], [e.high for e in est], alpha=0.2)
    if velocity:
        ax.plot(x, x, color="black", lw=0.8, label="achieved = commanded")
        ax.set_ylabel("mean x-velocity (m/s)")
    else:
        still = [analysis.iqm(per_seed(runs[0], "still", t)) for t in tasks]
        ax.plot(x, still, color="gray", ls="--", label="standing still")
        ax.set_ylabel("return")
    if not numeric:
        ax.set_xticks(x, tasks, rotation=20)
    ax.set_xlabel("commanded task")
    ax.set_title(title or "task response (IQM over seeds, 95% CI)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


def write(runs: Sequence[AgentEpisodes], folder: str | os.PathLike, title: str = "") -> Path:
    """``folder/evaluation.csv``, ``evaluation.md`` and ``task_response.png``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    table = rows(runs)
    columns = list(dict.fromkeys(k for row in table for k in row))
    with open(folder / "evaluation.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(table)
    (folder / "evaluation.md").write_text(markdown(runs))
    task_response(runs, folder / "task_response.png", title)
    return folder
