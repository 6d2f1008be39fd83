"""``studies/model_free.py`` (Brax's SAC through ``hip_jax.interfaces.brax_env``): its runs, task
levels, records, table and plot without training; a tiny SAC run only on demand.

The tiny run is skipped unless ``HIP_JAX_MODEL_FREE_SMOKE=1``: compiling Brax's SAC programs
(prefill, training epoch, evaluation) took 8.5 minutes on the 2 shared CPU cores with an empty
compilation cache and 2 minutes with a warm one, over the issue's 60-second bar for a test.
"""

import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hip_jax.interfaces import named

STUDIES = Path(__file__).resolve().parents[1] / "studies"
PAIR = "halfcheetah_target_velocity_pair_inter"
LEVELS = ("target_velocity=0", "target_velocity=2")


@pytest.fixture(scope="module")
def model_free():
    spec = importlib.util.spec_from_file_location("model_free", STUDIES / "model_free.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _fake_run(folder: Path, run: str, seeds: int, by_task: bool) -> None:
    (folder / run).mkdir(parents=True)
    still = {"all": -500.0, **(dict(zip(LEVELS, (0.0, -1000.0), strict=True)) if by_task else {})}
    meta = {"run": run, "episode_length": 500, "standing_still": still}
    (folder / run / "meta.json").write_text(json.dumps(meta))
    for seed in range(seeds):
        lines = []
        for i, step in enumerate((0, 5000, 10000)):
            rec = {"env_steps": step, "eval_return": -600.0 + 100 * i + seed, "wall_s": 1.0}
            if by_task:
                rec["returns_by_task"] = {LEVELS[0]: -100.0 + i, LEVELS[1]: None if i == 1
                                          else -900.0}
            lines.append(json.dumps(rec))
        (folder / run / f"seed{seed}.jsonl").write_text("\n".join(lines) + "\n")


def test_runs_levels_records_table_and_plot(model_free, tmp_path):
    assert model_free.parse_runs(f"halfcheetah,{PAIR}:task") == [("halfcheetah", False),
                                                                 (PAIR, True)]
    with pytest.raises(ValueError, match="NAME or NAME:task"):
        model_free.parse_runs("halfcheetah:oracle")
    assert model_free.main([str(tmp_path / "bad"), "--runs", "nope"]) == 2  # before compiling

    levels = model_free.task_levels(named.make(PAIR))
    assert [label for label, _ in levels] == list(LEVELS)
    np.testing.assert_array_equal([v for _, v in levels], [[0.0], [2.0]])
    assert model_free.task_levels(named.make("halfcheetah")) == []
    assert [k for k, _ in model_free.task_levels(named.make("cheetah_4"))] == [
        "stand_front", "stand_back", "run_front", "run_back"]

    metrics = {"eval/episode_reward": -500.0, "eval/episode_reward_std": 10.0,
               "eval/epoch_eval_time": 1.5, "training/sps": 70.0,
               # Brax's evaluator: per-episode sums averaged over 4 episodes, 3 of target 0
               "eval/episode_return|target_velocity=0": 3 * -20.0 / 4,
               "eval/episode_velocity|target_velocity=0": 3 * 0.1 * 500 / 4,
               "eval/episode_episodes|target_velocity=0": 3 / 4,
               "eval/episode_return|target_velocity=2": -950.0 / 4,
               "eval/episode_velocity|target_velocity=2": 1.0 * 500 / 4,
               "eval/episode_episodes|target_velocity=2": 1 / 4}
    rec = model_free.record(1000, metrics, levels, 500, time.time())
    assert rec["returns_by_task"] == pytest.approx({LEVELS[0]: -20.0, LEVELS[1]: -950.0})
    assert rec["velocity_by_task"] == pytest.approx({LEVELS[0]: 0.1, LEVELS[1]: 1.0})
    assert rec["train_sps"] == 70.0 and rec["eval_s"] == 1.5
    metrics["eval/episode_episodes|target_velocity=2"] = 0.0  # no episode of that target
    assert model_free.record(1000, metrics, levels, 500, 0.0)["returns_by_task"][LEVELS[1]] is None

    _fake_run(tmp_path, "halfcheetah", 2, by_task=False)
    _fake_run(tmp_path, f"{PAIR}+task", 3, by_task=True)
    assert model_free.main([str(tmp_path), "--plot-only"]) == 0
    rows = (tmp_path / "progress.csv").read_text().splitlines()
    assert rows[0] == ("run,seed,env_steps,eval_return,return target_velocity=0,"
                       "return target_velocity=2,standing_still,wall_s")
    assert len(rows) == 1 + 2 * 3 + 3 * 3
    assert rows[-1].startswith(f"{PAIR}+task,2,10000,-398.0,-98.0,-900.0,-500.0")
    assert (tmp_path / "curves.png").stat().st_size > 10_000


@pytest.mark.skipif(os.environ.get("HIP_JAX_MODEL_FREE_SMOKE") != "1",
                    reason="compiles Brax's SAC: minutes on 2 CPU cores (module docstring); "
                    "HIP_JAX_MODEL_FREE_SMOKE=1 runs it")
def test_tiny_sac_run(tmp_path):
    args = [sys.executable, str(STUDIES / "model_free.py"), str(tmp_path), "--runs", f"{PAIR}:task",
            "--seeds", "1", "--env-steps", "3000", "--min-replay", "500", "--evals", "3",
            "--episode-length", "50", "--eval-envs", "4"]
    subprocess.run(args, check=True, timeout=1200)
    folder = tmp_path / f"{PAIR}+task"
    meta = json.loads((folder / "meta.json").read_text())
    assert set(meta["standing_still"]) == {"all", *LEVELS}
    lines = [json.loads(x) for x in (folder / "seed0.jsonl").read_text().splitlines()]
    assert [x["env_steps"] for x in lines] == [0, 1752, 3000]
    assert all(np.isfinite(x["eval_return"]) for x in lines)
    assert lines[-1]["train_sps"] > 0 and set(lines[-1]["returns_by_task"]) == set(LEVELS)
    assert (tmp_path / "progress.csv").exists() and (tmp_path / "curves.png").exists()
