"""The host loop (hip_jax.training.runner) end to end, on the ``tiny`` preset: runs of every
agent, logs, determinism, resume, the run folder's checks, non-finite stops, sweeps, a killed
run.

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

import jax
import numpy as np
import pytest

from hip_jax import experiments
from hip_jax import run as run_command
from hip_jax.training.run_folder import read_metrics
from hip_jax.training.runner import NonFiniteError, Run, RunFolderError, first_nonfinite, seed_keys
from hip_jax.training.trainer import Trainer

EXP = "pendulum_2"
SEEDS = 2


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
    logs = [read_metrics(folder / f"seed_{s}" / "metrics.jsonl") for s in range(SEEDS)]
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
        # the actor's diagnostics every epoch (the saturated-pose trap, issue 18)
        assert {"imag_action_abs", "imag_action_sat", "actor_std", "imag_grad_reward",
                "imag_grad_value", "imag_outward", "imag_outward_value"} <= set(log[0])
        assert all(0.0 <= rec["imag_action_sat"] <= 1.0 for rec in log)
        # the return per task level: the 2 fixed evaluation episodes play swingup, then spin
        ev = log[1]
        assert [k for k in ev if k.startswith("eval_return[")] == [
            "eval_return[swingup]", "eval_return[spin]"]
        np.testing.assert_allclose(
            (ev["eval_return[swingup]"] + ev["eval_return[spin]"]) / 2, ev["eval_return"],
            rtol=1e-5, atol=1e-4)
        assert ev["eval_return_still[spin]"] is not None and 0 <= ev["eval_action_abs"] <= 1
    # Different seeds, different runs.
    assert [r["model_loss"] for r in logs[0]] != [r["model_loss"] for r in logs[1]]
    assert (folder / "config.json").exists() and (folder / "done.json").exists()
    assert any((folder / "seed_0" / "tb").iterdir())


def test_task_inputs_per_agent(runs):
    """Only HiP-Dreamer logs statistics of an inferred l; all agents share one code path."""
    hip = read_metrics(runs["hip"][0] / "seed_0" / "metrics.jsonl")[0]
    vanilla = read_metrics(runs["vanilla"][0] / "seed_0" / "metrics.jsonl")[0]
    assert "task_std" in hip and "task_std" not in vanilla


def test_same_seed_same_run(runs, tmp_path):
    folder, _, config = runs["hip"]
    Run(config, SEEDS, tmp_path, progress=False).execute()
    for s in range(SEEDS):
        a = read_metrics(folder / f"seed_{s}" / "metrics.jsonl")
        b = read_metrics(tmp_path / f"seed_{s}" / "metrics.jsonl")
        strip = lambda log: [{k: v for k, v in r.items() if k != "chunk_seconds"} for r in log]
        assert strip(a) == strip(b)


def test_resume_gives_the_uninterrupted_metrics(runs, tmp_path):
    folder, _, config = runs["hip"]
    assert Run(config, SEEDS, tmp_path, progress=False).execute(max_chunks=2) is None
    assert len(read_metrics(tmp_path / "seed_0" / "metrics.jsonl")) == 2 * config.train.eval_every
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
        assert strip(read_metrics(tmp_path / f"seed_{s}" / "metrics.jsonl")) == \
            strip(read_metrics(folder / f"seed_{s}" / "metrics.jsonl"))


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


def test_run_folder_of_the_old_format_is_refused(runs, tmp_path, capsys):
    _, _, config = runs["oracle"]
    (tmp_path / "config.json").write_text(json.dumps(
        {"config": json.loads(json.dumps(config.to_dict())), "seeds": SEEDS}))
    with pytest.raises(RunFolderError, match="older hip_jax .*format 1.* cannot be resumed"):
        Run(config, SEEDS, tmp_path, progress=False).execute()
    with pytest.raises(SystemExit) as exit_:  # the command line: exit 2 with the message
        run_command.main(["--exp", EXP, "--preset", "tiny", "--seeds", str(SEEDS),
                          "--out", str(tmp_path), "--no-progress"])
    assert exit_.value.code == 2 and "older hip_jax" in capsys.readouterr().err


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
        assert read_metrics(tmp_path / agent / "seed_1" / "metrics.jsonl")[-1]["model_loss"] == \
            read_metrics(runs[agent][0] / "seed_1" / "metrics.jsonl")[-1]["model_loss"]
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
        assert strip(read_metrics(tmp_path / f"seed_{s}" / "metrics.jsonl")) == \
            strip(read_metrics(folder / f"seed_{s}" / "metrics.jsonl"))


