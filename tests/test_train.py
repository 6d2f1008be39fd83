"""The end-to-end trainer and its host loop (issues 4 and 5), on the ``tiny`` preset.

Every run here uses the same small shapes (pendulum_2: the DMC pendulum with two skills, so the
oracle has a task vector; 2 seeds vmapped), so the compiled programs are shared between tests and,
through the persistent compilation cache, with the command-line subprocesses.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from hip_jax import experiments
from hip_jax.training.runner import NonFiniteError, Run, RunFolderError, first_nonfinite, seed_keys
from hip_jax.training.trainer import Trainer

EXP = "pendulum_2"
SEEDS = 2


def read(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One finished tiny run per agent, 2 seeds vmapped."""
    out = {}
    for agent in experiments.AGENTS:
        folder = tmp_path_factory.mktemp(f"run_{agent}")
        config = experiments.build(EXP, agent, "tiny")
        result = Run(config, SEEDS, folder, progress=False).execute()
        out[agent] = (folder, result, config)
    return out


@pytest.mark.parametrize("agent", list(experiments.AGENTS))
def test_every_agent_trains_and_logs_finite_metrics(runs, agent):
    folder, result, config = runs[agent]
    trainer = Trainer(config)
    t, r = config.train, config.env.action_repeat
    # the budget in env steps: 80 random steps, then epochs of 2 envs x 40 steps up to 480;
    # 5 epochs in chunks of 2, the last chunk stopping after its first epoch
    assert (trainer.num_epochs, trainer.num_chunks, t.eval_every) == (5, 3, 2)
    per_epoch = t.num_envs * trainer.epoch_steps * r
    seed_steps = t.num_envs * trainer.prefill_steps * r
    assert (per_epoch, seed_steps) == (80, 80) and seed_steps + 5 * per_epoch == t.env_steps
    assert len(result["final_eval_return"]) == SEEDS
    logs = [read(folder / f"seed_{s}" / "metrics.jsonl") for s in range(SEEDS)]
    for log in logs:
        assert [r["epoch"] for r in log] == [1, 2, 3, 4, 5]
        assert [r["env_steps"] for r in log] == [seed_steps + per_epoch * (e + 1)
                                                  for e in range(5)]
        for rec in log:
            for k, v in rec.items():
                if isinstance(v, float):
                    assert math.isfinite(v), (k, rec["epoch"])
            assert rec["params_finite"] == 1.0
            # an evaluation at the end of every chunk (epochs 2, 4 and the partial chunk's 5)
            assert (rec["eval_return"] is not None) == (rec["epoch"] in (2, 4, 5))
            # pendulum's 40-step episodes fit one epoch: one ends in each of the 2 envs
            assert rec["train_episodes"] == t.num_envs and rec["episode_length"] == 40.0
        assert {"model_loss", "actor_loss", "value_loss", "kl", "train_return",
                "eval_length"} <= set(log[0])
        assert log[1]["eval_length"] == 40.0
    # Different seeds, different runs.
    assert [r["model_loss"] for r in logs[0]] != [r["model_loss"] for r in logs[1]]
    assert (folder / "config.json").exists() and (folder / "done.json").exists()
    assert any((folder / "seed_0" / "tb").iterdir())


def test_task_inputs_per_agent(runs):
    """Only HiP-Dreamer logs statistics of an inferred l; all agents share one code path."""
    hip = read(runs["hip"][0] / "seed_0" / "metrics.jsonl")[0]
    vanilla = read(runs["vanilla"][0] / "seed_0" / "metrics.jsonl")[0]
    assert "task_std" in hip and "task_std" not in vanilla


def test_same_seed_same_run(runs, tmp_path):
    folder, _, config = runs["hip"]
    Run(config, SEEDS, tmp_path, progress=False).execute()
    for s in range(SEEDS):
        a = read(folder / f"seed_{s}" / "metrics.jsonl")
        b = read(tmp_path / f"seed_{s}" / "metrics.jsonl")
        strip = lambda log: [{k: v for k, v in r.items() if k != "chunk_seconds"} for r in log]
        assert strip(a) == strip(b)


def test_resume_gives_the_uninterrupted_metrics(runs, tmp_path):
    folder, _, config = runs["hip"]
    assert Run(config, SEEDS, tmp_path, progress=False).execute(max_chunks=2) is None
    assert len(read(tmp_path / "seed_0" / "metrics.jsonl")) == 2 * config.train.eval_every
    # A later process starts from the checkpoint of chunk 2.
    run = Run(config, SEEDS, tmp_path, progress=False)
    result = run.execute()
    assert result == runs["hip"][1]
    from hip_jax.training.checkpoint import Checkpointer

    meta = Checkpointer(tmp_path / "checkpoints", read_only=True)
    _, metadata = meta.restore(like=jax.eval_shape(jax.vmap(run.trainer.init),
                                                   seed_keys(SEEDS)))
    assert metadata["eval_history"][-1] == result["final_eval_return"]
    assert len(metadata["eval_history"]) == run.trainer.num_chunks
    strip = lambda log: [{k: v for k, v in r.items() if k != "chunk_seconds"} for r in log]
    for s in range(SEEDS):
        assert strip(read(tmp_path / f"seed_{s}" / "metrics.jsonl")) == \
            strip(read(folder / f"seed_{s}" / "metrics.jsonl"))


def test_a_finished_run_is_not_rerun(runs):
    folder, result, config = runs["vanilla"]
    before = (folder / "seed_0" / "metrics.jsonl").read_text()
    assert Run(config, SEEDS, folder, progress=False).execute() == result
    assert (folder / "seed_0" / "metrics.jsonl").read_text() == before


def test_run_folder_refuses_another_config(runs):
    folder, _, config = runs["oracle"]
    other = experiments.apply_overrides(config, ["agent.model_lr=1e-3"])
    with pytest.raises(ValueError, match="different config"):
        Run(other, SEEDS, folder, progress=False).execute()


def test_run_folder_of_the_old_format_is_refused(runs, tmp_path):
    _, _, config = runs["oracle"]
    (tmp_path / "config.json").write_text(json.dumps(
        {"config": json.loads(json.dumps(config.to_dict())), "seeds": SEEDS}))
    with pytest.raises(RunFolderError, match="older hip_jax .*format 1.* cannot be resumed"):
        Run(config, SEEDS, tmp_path, progress=False).execute()
    proc = cli("hip_jax.run", "--exp", EXP, "--preset", "tiny", "--seeds", str(SEEDS),
               "--out", str(tmp_path), "--no-progress")
    assert proc.returncode == 2 and "older hip_jax" in proc.stderr, proc.stderr[-2000:]


def test_nonfinite_detection_names_quantity_seed_and_epoch():
    metrics = {"model_loss": np.array([[1.0, 2.0, 3.0], [1.0, np.nan, np.inf]]),
               "actor_loss": np.array([[1.0, np.inf, 1.0], [0.0, 0.0, 0.0]]),
               "params_finite": np.ones((2, 3))}
    assert first_nonfinite(metrics, first_epoch=10) == "non-finite actor_loss at epoch 12, seed 0"
    metrics["params_finite"][1, 0] = 0.0
    assert "parameter" in first_nonfinite(metrics, 0) and "epoch 1, seed 1" in \
        first_nonfinite(metrics, 0)
    assert first_nonfinite({"a": np.zeros((2, 3))}, 0) is None


def test_nonfinite_run_stops_with_a_message(runs, tmp_path):
    """A learning rate that makes the world model diverge stops the run, naming what and when."""
    _, _, config = runs["vanilla"]
    bad = experiments.apply_overrides(config, ["agent.model_lr=1e12", "agent.grad_clip=1e30"])
    with pytest.raises(NonFiniteError, match=r"non-finite .* at epoch \d+, seed \d"):
        Run(bad, SEEDS, tmp_path, progress=False).execute()


def cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True,
                          timeout=900, env={**os.environ, **(env or {})})


@pytest.mark.parametrize("args, needle", [
    (("hip_jax.run", "--exp", "hopper_mas_intra"), "hopper_mass_intra"),
    (("hip_jax.run", "--exp", EXP, "--agent", "dreamer"), "vanilla"),
    (("hip_jax.run", "--exp", EXP, "--preset", "huge"), "smoke"),
    (("hip_jax.run", "--exp", EXP, "agent.model_l=1"), "model_lr"),
    (("hip_jax.run", "--exp", EXP, "agent.horizon=-3"), "horizon"),
    (("hip_jax.run", "--exp", EXP, "train.episode_length=5000"), "episode_length"),
    (("hip_jax.run", "--exp", "hopper_mass_intra", "env.schedule=weekly"), "intra"),
    (("hip_jax.sweep", "--exp", EXP, "--agents", "hip,ppo"), "oracle"),
])
def test_cli_rejects_bad_input_before_compiling(args, needle):
    proc = cli(*args)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert needle in proc.stderr


def test_cli_lists_every_experiment():
    proc = cli("hip_jax.run", "--list")
    assert proc.returncode == 0
    for name in ("hopper_mass_intra", "halfcheetah_target_velocity_inter",
                 "walker2d_friction_inter", "cheetah_4", "halfcheetah_wind+target_velocity_inter"):
        assert name in proc.stdout


def test_sweep_writes_statistics_and_skips_finished_work(runs, tmp_path):
    args = ("hip_jax.sweep", "--exp", EXP, "--agents", "hip,vanilla", "--seeds", str(SEEDS),
            "--preset", "tiny", "--out", str(tmp_path), "--no-progress")
    proc = cli(*args)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in ("summary.csv", "curves.png", "final_table.md"):
        assert (tmp_path / name).stat().st_size > 0
    rows = (tmp_path / "summary.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * SEEDS
    # The sweep's runs are the same programs as the runs above: same metrics.
    for agent in ("hip", "vanilla"):
        assert read(tmp_path / agent / "seed_1" / "metrics.jsonl")[-1]["model_loss"] == \
            read(runs[agent][0] / "seed_1" / "metrics.jsonl")[-1]["model_loss"]
    again = cli(*args)
    assert again.returncode == 0
    assert again.stdout.count("final evaluation return") == 2


def test_a_killed_run_resumes_from_its_last_checkpoint(runs, tmp_path):
    """SIGKILL a run at a random moment after its first checkpoint (a save may be in flight);
    rerunning the command finishes it with the metrics of an uninterrupted run."""
    folder, result, _ = runs["hip"]
    args = [sys.executable, "-m", "hip_jax.run", "--exp", EXP, "--agent", "hip", "--seeds",
            str(SEEDS), "--preset", "tiny", "--out", str(tmp_path), "--no-progress"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ckpt = tmp_path / "checkpoints"
    deadline = time.time() + 600
    while time.time() < deadline and proc.poll() is None:
        if ckpt.is_dir() and any(p.name.isdigit() for p in ckpt.iterdir()):
            break
        time.sleep(0.05)
    time.sleep(float(np.random.default_rng().uniform(0.0, 0.5)))
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    steps = sorted(int(p.name) for p in ckpt.iterdir() if p.name.isdigit())
    assert steps, "the run was killed before its first checkpoint"
    again = cli(*args[2:])
    assert again.returncode == 0, again.stderr[-3000:]
    assert json.loads((tmp_path / "done.json").read_text()) == result
    strip = lambda log: [{k: v for k, v in r.items() if k != "chunk_seconds"} for r in log]
    for s in range(SEEDS):
        assert strip(read(tmp_path / f"seed_{s}" / "metrics.jsonl")) == \
            strip(read(folder / f"seed_{s}" / "metrics.jsonl"))


@pytest.mark.parametrize("name, agent", [
    ("hopper_mass_intra", "oracle"), ("halfcheetah_wind+target_velocity_inter", "oracle"),
])
def test_representative_experiments_trace_through_the_trainer(name, agent):
    """Perturbed locomotion (a terminating robot with mass changes; a combination of a
    dynamics and an objective change) traces through init and chunk with its oracle task
    vector. The compiled representatives are pendulum_2 above (DMC multi-task) and HalfCheetah in
    the learning test; every registry entry builds its config and env in test_experiments."""
    trainer = Trainer(experiments.build(name, agent, "tiny"))
    keys = seed_keys(2)
    state = jax.eval_shape(jax.vmap(trainer.init), keys)
    state, metrics = jax.eval_shape(jax.vmap(trainer.chunk), state)
    assert metrics["eval"]["eval_return"].shape == (2,)
    assert metrics["epochs"]["model_loss"].shape == (2, trainer.config.train.eval_every)
    assert state.buffer.task.shape[-1] == trainer.env.task_size > 0
