"""hip_jax.plot on synthetic run folders: discovery, partial files, CSV, table, PNG, CLI."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import matplotlib.colors
import matplotlib.image
import numpy as np
import pytest

from hip_jax.cli import plot as plot_command
from hip_jax.report import analysis
from hip_jax.report import plots as plot

EPOCHS, STEPS_PER_EPOCH, EVAL_EVERY = 10, 1000, 2


def _ret(agent: str, seed: int, epoch: int) -> float:
    base = {"hip": 50.0, "dreamer": 20.0}[agent]
    return base * (epoch + 1) + 7.0 * seed + (0.5 if agent == "hip" else -0.25)


def _write_run(run_dir, agent, seeds, epochs, partial_last_line=()):
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        json.dump({"agent": agent}, f)
    for seed in seeds:
        d = os.path.join(run_dir, f"seed_{seed}")
        os.makedirs(os.path.join(d, "tb"), exist_ok=True)
        with open(os.path.join(d, "metrics.jsonl"), "w") as f:
            for epoch in range(epochs[seed]):
                evaluated = (epoch + 1) % EVAL_EVERY == 0
                record = {
                    "epoch": epoch,
                    "env_steps": (epoch + 1) * STEPS_PER_EPOCH,
                    "eval_return": _ret(agent, seed, epoch) if evaluated else None,
                    "model_loss": 1.0 / (epoch + 1),
                }
                f.write(json.dumps(record) + "\n")
            if seed in partial_last_line:  # a writer killed mid-line
                f.write('{"epoch": 99, "env_steps": 99000, "eval_ret')


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    # hip: seed 2 stopped after 6 epochs and its file ends in a half-written line.
    _write_run(root / "hip", "hip", [0, 1, 2], {0: 10, 1: 10, 2: 6}, partial_last_line=(2,))
    _write_run(root / "dreamer", "dreamer", [0, 1], {0: 10, 1: 10})
    return root


def test_read_metrics_tolerates_partial_and_damaged_lines(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_text(
        '{"epoch": 0, "env_steps": 10, "eval_return": 1.5}\n'
        "not json\n"
        '{"epoch": 1, "env_steps": 20, "eval_return": NaN}\n'
        '{"epoch": 2, "eval_return": 3.0}\n'  # no env_steps: dropped
        '{"epoch": 3, "env_steps": 40, "eval_return": 2.5}\n'
        '{"epoch": 4, "env_st'
    )
    with pytest.warns(UserWarning, match="line 2"):
        records = plot.read_metrics(path)
    assert [r["epoch"] for r in records] == [0, 1, 3]


def test_find_runs_and_eval_matrix(sweep):
    runs = {r.agent: r for r in plot.find_runs(sweep)}
    assert sorted(runs) == ["dreamer", "hip"]
    assert sorted(runs["hip"].records) == [0, 1, 2]
    assert len(runs["hip"].records[2]) == 6  # the partial line was skipped
    steps, scores, seeds = plot.eval_matrix(runs["hip"])
    assert seeds == [0, 1, 2]
    assert steps.tolist() == [2000.0, 4000.0, 6000.0, 8000.0, 10000.0]
    assert scores[0].tolist() == [_ret("hip", 0, e) for e in (1, 3, 5, 7, 9)]
    assert np.isnan(scores[2, 3:]).all() and not np.isnan(scores[2, :3]).any()
    # A single run folder is found as one agent named after the folder.
    (single,) = plot.find_runs(sweep / "dreamer")
    assert single.agent == "dreamer" and sorted(single.records) == [0, 1]


def test_report_writes_csv_table_and_png(sweep, tmp_path):
    out = tmp_path / "figs" / "curves.png"
    paths = plot.make_report(sweep, out=out, reps=300, seed=0)
    assert paths["curves"] == str(out)
    assert paths["summary"] == str(tmp_path / "figs" / "summary.csv")

    with open(paths["summary"], newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == plot.SUMMARY_COLUMNS
    by_key = {(r["agent"], int(r["seed"])): r for r in rows}
    assert sorted(by_key) == [("dreamer", 0), ("dreamer", 1), ("hip", 0), ("hip", 1), ("hip", 2)]
    hip2 = by_key[("hip", 2)]
    assert int(hip2["epochs"]) == 6 and int(hip2["env_steps"]) == 6000
    assert int(hip2["final_eval_env_steps"]) == 6000 and int(hip2["n_evals"]) == 3
    assert float(hip2["final_eval_return"]) == _ret("hip", 2, 5)
    d1 = by_key[("dreamer", 1)]
    assert float(d1["final_eval_return"]) == float(d1["best_eval_return"]) == _ret("dreamer", 1, 9)

    table = open(paths["table"]).read()
    rows_md = [line for line in table.splitlines() if line.startswith("| hip")]
    assert len(rows_md) == 1
    finals = [_ret("hip", 0, 9), _ret("hip", 1, 9), _ret("hip", 2, 5)]
    # no diagnostics logged: "-" in their columns, no standing-still line
    assert f"| hip | 3 | 6000-10000 | - | - | {analysis.iqm(finals):.1f} [" in rows_md[0]
    assert "| dreamer | 2 | 10000 |" in table and "Standing still" not in table
    assert hip2["final_task_r2"] == "" and hip2["final_eval_return_still"] == ""

    image = matplotlib.image.imread(paths["curves"])[..., :3]
    assert image.shape[0] > 300 and image.shape[1] > 500
    for color in ("C0", "C1"):  # both agents' lines are drawn
        rgb = np.array(matplotlib.colors.to_rgb(color))
        assert np.sum(np.all(np.abs(image - rgb) < 0.02, axis=-1)) > 100, color


def test_report_carries_the_reference_and_the_diagnostics(tmp_path):
    """eval_return_still, task_r2 and eval_reward_mse of the final evaluation reach the summary
    and the table; the standing-still reference is drawn as a dashed grey line."""
    run = tmp_path / "hip"
    for seed in (0, 1):
        (run / f"seed_{seed}").mkdir(parents=True)
        records = [dict(epoch=e, env_steps=1000 * (e + 1), eval_return=100.0 * e + seed,
                        eval_return_still=-500.0 - seed, task_r2=0.1 * e + 0.2 * seed,
                        eval_reward_mse=1.0 / (e + 1)) for e in range(3)]
        (run / f"seed_{seed}" / "metrics.jsonl").write_text(
            "".join(json.dumps(r) + "\n" for r in records))
    paths = plot.make_report(run, reps=100)
    with open(paths["summary"], newline="") as f:
        rows = {int(r["seed"]): r for r in csv.DictReader(f)}
    assert float(rows[1]["final_task_r2"]) == pytest.approx(0.4)
    assert float(rows[0]["final_eval_return_still"]) == -500.0
    assert float(rows[0]["final_eval_reward_mse"]) == pytest.approx(1 / 3)
    table = open(paths["table"]).read()
    assert "| hip | 2 | 3000 | 0.3 | 0.333 |" in table
    assert "Standing still (zero actions) on the same evaluation episodes: -500.5." in table
    image = matplotlib.image.imread(paths["curves"])[..., :3]
    per_row = np.all(np.abs(image - 0.4) < 0.1, axis=-1).sum(1)  # antialiased dashes
    assert per_row.max() > 200 and np.argmax(per_row) > image.shape[0] // 2  # low on the axes


def test_report_at_a_step_compares_runs_at_equal_budget(sweep, tmp_path):
    """--at-step: hip's seed 2 stopped at 6,000 env steps, so ``common`` is 6,000 and every
    seed's "final" is its evaluation there; an integer cuts at that step; a step before any
    evaluation or a bad value is refused (exit 2 on the command line)."""
    runs = plot.find_runs(sweep)
    assert plot.common_eval_step(runs) == 6000
    paths = plot.make_report(sweep, out=tmp_path / "c" / "curves.png", reps=100,
                             at_step="common")
    with open(paths["summary"], newline="") as f:
        rows = {(r["agent"], int(r["seed"])): r for r in csv.DictReader(f)}
    assert {int(r["final_eval_env_steps"]) for r in rows.values()} == {6000}
    assert float(rows[("dreamer", 1)]["final_eval_return"]) == _ret("dreamer", 1, 5)
    assert float(rows[("hip", 0)]["best_eval_return"]) == _ret("hip", 0, 5)
    table = open(paths["table"]).read()
    assert "| dreamer | 2 | 6000 |" in table and "at or before 6000 env steps" in table
    paths = plot.make_report(sweep, out=tmp_path / "i" / "curves.png", reps=100, at_step=4500)
    with open(paths["summary"], newline="") as f:
        assert {int(r["final_eval_env_steps"]) for r in csv.DictReader(f)} == {4000}
    with pytest.raises(ValueError, match="no evaluation at or before it"):
        plot.make_report(sweep, out=tmp_path / "e" / "curves.png", at_step=1000)
    with pytest.raises(SystemExit) as exc:
        plot_command.main([str(sweep), "--out", str(tmp_path / "x.png"), "--at-step", "soon"])
    assert exc.value.code == 2


def test_cli(sweep, tmp_path):
    out = tmp_path / "cli.png"
    assert plot_command.main([str(sweep / "hip"), "--out", str(out), "--reps", "100"]) == 0
    assert out.stat().st_size > 10_000 and (tmp_path / "final_table.md").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SystemExit) as exc:
        plot_command.main([str(empty)])
    assert exc.value.code == 2
    proc = subprocess.run(
        [sys.executable, "-m", "hip_jax.plot", str(tmp_path / "missing")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "does not exist" in proc.stderr and "Traceback" not in proc.stderr
