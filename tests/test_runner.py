"""The host loop (hip_jax.runs.runner) end to end, on the ``tiny`` preset: runs of every
agent, logs, determinism, resume, extension to a larger budget, the run folder's checks,
non-finite stops, sweeps, a killed run, a run stopped by SIGTERM, a full disk and damaged
checkpoints.

Every run here uses the same small shapes (pendulum_2: the DMC pendulum with two skills, so the
oracle has a task vector; 2 seeds vmapped), so the compiled programs are shared between tests and,
through the persistent compilation cache, with the command-line subprocesses.
"""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import jax
import numpy as np
import pytest

from hip_jax import experiments
from hip_jax.cli import run as run_command
from hip_jax.run_folder import read_metrics
from hip_jax.runs.run_log import episode_spread_metrics
from hip_jax.runs.runner import NonFiniteError, Run, RunFolderError, first_nonfinite, seed_keys
from hip_jax.training.trainer import Trainer

EXP = "pendulum_2"
SEEDS = 2


class _Runs(dict):
    """``runs[agent]``: ``(folder, result, config)`` of one finished tiny run of that agent, made
    when a test first asks for it (a selection of tests runs only the agents it needs)."""

    def __init__(self, factory):
        super().__init__()
        self.factory = factory

    def __missing__(self, agent):
        folder = self.factory.mktemp(f"run_{agent}")
        config = experiments.build(EXP, agent, "tiny")
        result = Run(config, SEEDS, folder, progress=False).execute()
        self[agent] = (folder, result, config)
        return self[agent]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One finished tiny run per agent, 2 seeds vmapped."""
    return _Runs(tmp_path_factory)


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
        # the actor's diagnostics every epoch (the saturated-pose trap, results/behavior-search/)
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
        # the spread over the episodes (one per level here): the median of two is their mean
        levels = [ev["eval_return[swingup]"], ev["eval_return[spin]"]]
        np.testing.assert_allclose(ev["eval_return_median"], np.mean(levels), rtol=1e-5,
                                   atol=1e-4)
        np.testing.assert_allclose(ev["eval_return_min"], min(levels), rtol=1e-5, atol=1e-4)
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


def test_a_resumed_run_lowers_its_chunk_to_the_fresh_runs_program(runs, tmp_path):
    """The chunk a resumed run compiles is the program a fresh run compiled, so a resume takes it
    from the persistent compilation cache. Restored arrays are committed to the device and a
    jitted init's outputs were not: ``jax.jit`` annotated the restored arguments' shardings and
    every resume compiled its chunk again (minutes, found 2026-12-24)."""
    from hip_jax.runs.checkpoint import Checkpointer
    from hip_jax.runs.runner import keys_of, seed_ids

    _, _, config = runs["hip"]
    assert Run(config, SEEDS, tmp_path / "run", progress=False).execute(max_chunks=1) is None
    run = Run(config, SEEDS, tmp_path / "run", progress=False)
    ids = seed_ids(SEEDS)
    init = jax.jit(lambda i: jax.vmap(run.trainer.init)(keys_of(i)))
    _, fresh, _ = run._restore(Checkpointer(tmp_path / "empty"), init, ids)
    start, restored, _ = run._restore(Checkpointer(tmp_path / "run" / "checkpoints"), init, ids)
    assert start == 1
    chunk = jax.jit(jax.vmap(run.trainer.chunk, in_axes=(0, None)))
    active = np.asarray(run.trainer.active_epochs(start))
    assert chunk.lower(restored, active).as_text() == chunk.lower(fresh, active).as_text()


def test_resume_gives_the_uninterrupted_metrics(runs, tmp_path):
    folder, _, config = runs["hip"]
    assert Run(config, SEEDS, tmp_path, progress=False).execute(max_chunks=2) is None
    assert len(read_metrics(tmp_path / "seed_0" / "metrics.jsonl")) == 2 * config.train.eval_every
    # A later process starts from the checkpoint of chunk 2.
    run = Run(config, SEEDS, tmp_path, progress=False)
    result = run.execute()
    assert result == runs["hip"][1]
    from hip_jax.runs.checkpoint import Checkpointer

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
    # the message names what differs (a registry change, say Hopper's agent.pcont = true,
    # makes an old folder refuse the same command)
    with pytest.raises(ValueError, match=r"different config, .*agent\.model_lr: 0\.0006 -> 0\.001"):
        Run(other, SEEDS, folder, progress=False).execute()
    # Another first seed (--seed-offset) would restore seeds 0..'s checkpoints under the seed
    # folders of others: refused too, with or without --extend.
    with pytest.raises(RunFolderError, match=r"different config, seed count or first seed "
                                             r"\(offset: 0 -> 5\)"):
        Run(config, SEEDS, folder, offset=5, progress=False).execute()
    with pytest.raises(RunFolderError, match=r"only train.env_steps may change, and offset: "
                                             r"0 -> 5"):
        Run(config, SEEDS, folder, offset=5, extend=True, progress=False).execute()
    assert not (folder / "seed_5").exists()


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


def test_extend_gives_the_metrics_of_the_larger_budget_from_the_start(runs, tmp_path):
    """``--extend``: a finished run of 480 env steps (its last chunk cut short by the budget)
    continued to 800 logs exactly what a run of 800 from the start logs (hip_jax.runs.
    extension): the short chunk's checkpoint is set aside, the replay grows."""
    folder, _, config = runs["hip"]
    longer = experiments.apply_overrides(config, ["train.env_steps=800"])
    straight = Run(longer, SEEDS, tmp_path / "straight", progress=False).execute()
    extended = tmp_path / "extended"
    shutil.copytree(folder, extended)
    with pytest.raises(RunFolderError, match="add --extend"):
        Run(longer, SEEDS, extended, progress=False).execute()
    other = experiments.apply_overrides(longer, ["agent.discount=0.9"])
    with pytest.raises(RunFolderError, match=r"only train.env_steps may change, and "
                                             r"agent.discount: 0.99 -> 0.9"):
        Run(other, SEEDS, extended, extend=True, progress=False).execute()
    shorter = experiments.apply_overrides(config, ["train.env_steps=400"])
    with pytest.raises(RunFolderError, match="allowed at least its 480"):
        Run(shorter, SEEDS, extended, extend=True, progress=False).execute()
    run = Run(longer, SEEDS, extended, extend=True, progress=False)
    assert run.trainer.num_chunks == 5 and Trainer(config).num_chunks == 3
    assert run.execute() == straight
    strip = lambda log: [{k: v for k, v in r.items() if k != "chunk_seconds"} for r in log]
    for s in range(SEEDS):
        got = strip(read_metrics(extended / f"seed_{s}" / "metrics.jsonl"))
        assert got == strip(read_metrics(tmp_path / "straight" / f"seed_{s}" / "metrics.jsonl"))
        assert got[:4] == strip(read_metrics(folder / f"seed_{s}" / "metrics.jsonl"))[:4]
    assert json.loads((extended / "config.json").read_text())["extended"] == [480]
    assert (extended / "checkpoints" / "3.shorter-budget").is_dir()
    # extending again to the same budget is a plain resume of a finished run
    assert Run(longer, SEEDS, extended, extend=True, progress=False).execute() == straight
    # a run of one short chunk has nothing to go on from: extended, it starts over
    short = experiments.apply_overrides(config, ["train.env_steps=160"])
    assert Run(short, SEEDS, tmp_path / "short", progress=False).execute() is not None
    assert Run(config, SEEDS, tmp_path / "short", extend=True, progress=False).execute() == \
        runs["hip"][1]
    for s in range(SEEDS):
        assert strip(read_metrics(tmp_path / "short" / f"seed_{s}" / "metrics.jsonl")) == \
            strip(read_metrics(folder / f"seed_{s}" / "metrics.jsonl"))


def test_episode_spread_metrics_on_planted_returns():
    """The median and lowest return per seed, over its evaluation episodes:
    one failed episode moves the mean, not the median."""
    returns = np.array([[700.0, 710.0, -300.0, 690.0, 705.0], [5.0, -3.0, 0.0, 1.0, 2.0]])
    got = episode_spread_metrics({"returns": returns})
    np.testing.assert_array_equal(got["eval_return_median"], [700.0, 1.0])
    np.testing.assert_array_equal(got["eval_return_min"], [-300.0, -3.0])
    assert returns[0].mean() < got["eval_return_median"][0] - 150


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




def _strip(log):
    return [{k: v for k, v in r.items() if k != "chunk_seconds"} for r in log]


def _same_metrics(folder, reference):
    for s in range(SEEDS):
        assert _strip(read_metrics(folder / f"seed_{s}" / "metrics.jsonl")) == \
            _strip(read_metrics(reference / f"seed_{s}" / "metrics.jsonl"))


def _steps(folder):
    return sorted(int(p.name) for p in (folder / "checkpoints").iterdir() if p.name.isdigit())


# The command line, with chunk HOLD's records held until the signal has come: the stop is then at
# the boundary of that chunk however the machine's load delays the signal.
HOLD_CHUNK = textwrap.dedent("""
    import os, runpy, sys, time
    from hip_jax.runs import preemption, runner
    log, hold = runner.log_chunk, int(os.environ["HOLD"])
    def held(c, *args):
        log(c, *args)
        deadline = time.time() + 300
        while c == hold and not preemption._ACTIVE.requested and time.time() < deadline:
            time.sleep(0.01)
    runner.log_chunk = held
    sys.argv[0] = "hip_jax.run"
    runpy.run_module("hip_jax.run", run_name="__main__")
""")


def _signal_after_records(args, metrics, hold, lines):
    """Start the held command line, send SIGTERM once ``metrics`` has ``lines`` records, return
    ``(returncode, stderr)``."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD_CHUNK, *args], env={
        **os.environ, "HOLD": str(hold)}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        text=True)
    deadline = time.time() + 600
    while proc.poll() is None and time.time() < deadline and not (
            metrics.exists() and len(metrics.read_text().splitlines()) >= lines):
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=600)[1]
    return proc.returncode, err


def test_sigterm_stops_at_a_chunk_boundary_and_the_rerun_gives_the_uninterrupted_metrics(
        runs, tmp_path):
    """SIGTERM after the first metrics record: the run checkpoints chunk 1 (checkpoint_every=3
    would not), says so and exits 143; the same command again finishes it with the metrics of an
    uninterrupted run."""
    folder, result, _ = runs["hip"]
    args = ["--exp", EXP, "--agent", "hip", "--seeds", str(SEEDS), "--preset", "tiny", "--out",
            str(tmp_path), "--no-progress", "train.checkpoint_every=3"]
    metrics = tmp_path / "seed_0" / "metrics.jsonl"
    returncode, err = _signal_after_records(args, metrics, hold=0, lines=1)
    assert returncode == 143, err[-3000:]
    assert "SIGTERM received: stopping after the current chunk" in err
    assert "stopped by SIGTERM after chunk 1 of 3, checkpoint saved" in err
    assert "Traceback" not in err
    assert _steps(tmp_path) == [1] and len(read_metrics(metrics)) == 2
    assert not (tmp_path / "done.json").exists() and not (tmp_path / "run.lock").exists()
    again = cli("hip_jax.run", *args)
    assert again.returncode == 0, again.stderr[-3000:]
    assert json.loads((tmp_path / "done.json").read_text()) == result
    assert not (tmp_path / "run.lock").exists()  # released on a normal exit too
    _same_metrics(tmp_path, folder)


def test_sigterm_in_the_last_chunk_lets_the_run_finish(runs, tmp_path):
    """SIGTERM once the last chunk's records are written: there is nothing left to resume, so
    the run ends as a finished one (exit 0, done.json, the uninterrupted metrics) instead of
    asking for a rerun."""
    folder, result, _ = runs["hip"]
    args = ["--exp", EXP, "--agent", "hip", "--seeds", str(SEEDS), "--preset", "tiny", "--out",
            str(tmp_path), "--no-progress", "train.checkpoint_every=3"]
    lines = len(read_metrics(folder / "seed_0" / "metrics.jsonl"))
    returncode, err = _signal_after_records(args, tmp_path / "seed_0" / "metrics.jsonl",
                                            hold=2, lines=lines)
    assert returncode == 0, err[-3000:]
    assert "SIGTERM received: stopping after the current chunk" in err
    assert "stopped by SIGTERM" not in err and "Traceback" not in err
    assert json.loads((tmp_path / "done.json").read_text()) == result
    assert not (tmp_path / "run.lock").exists()
    _same_metrics(tmp_path, folder)


def test_a_full_disk_and_a_damaged_checkpoint_leave_a_resumable_run(runs, tmp_path, capsys,
                                                                     monkeypatch):
    """The disk fills up while chunk 2's metrics are written (half a line lands), then while
    chunk 3's checkpoint is saved: each time the command stops with exit code 4 and a message,
    the checkpoints and metrics before intact. Then the latest checkpoint (chunk 2) is damaged:
    the rerun warns, sets it aside, resumes from chunk 1, and ends with the uninterrupted
    metrics."""
    from hip_jax import run_folder
    from hip_jax.runs.checkpoint import Checkpointer, CorruptCheckpointWarning

    folder, result, _ = runs["hip"]
    args = ["--exp", EXP, "--agent", "hip", "--seeds", str(SEEDS), "--preset", "tiny", "--out",
            str(tmp_path), "--no-progress"]
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    append = run_folder.append_metrics

    def append_until_full(path, records):
        records = list(records)
        if records[0]["epoch"] == 3 and "seed_1" in str(path):
            with open(path, "a") as f:
                f.write(json.dumps(records[0])[:20])
            raise full
        append(path, records)

    with monkeypatch.context() as m:
        m.setattr(run_folder, "append_metrics", append_until_full)
        assert run_command.main(args) == 4
    err = capsys.readouterr().err
    assert "error: " in err and "writing metrics" in err and "No space left" in err
    assert "last complete checkpoint: chunk 1" in err and "rerun the same command" in err
    assert _steps(tmp_path) == [1] and not (tmp_path / "run.lock").exists()
    assert read_metrics(tmp_path / "seed_1" / "metrics.jsonl")[-1]["epoch"] == 2

    save = Checkpointer.save

    def save_until_full(self, step, *a, **k):
        if step == 3:
            raise full
        return save(self, step, *a, **k)

    with monkeypatch.context() as m:
        m.setattr(Checkpointer, "save", save_until_full)
        assert run_command.main(args) == 4
    err = capsys.readouterr().err
    assert "writing a checkpoint" in err and "last complete checkpoint: chunk 2" in err
    assert _steps(tmp_path) == [1, 2]

    state = tmp_path / "checkpoints" / "2" / "state"
    data = max((p for p in state.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    with open(data, "r+b") as f:
        f.seek(data.stat().st_size // 2)
        f.write(bytes(range(256)) * 4)
    with pytest.warns(CorruptCheckpointWarning, match="checkpoints/2: "):
        assert run_command.main(args) == 0
    assert (tmp_path / "checkpoints" / "2.corrupt").is_dir() and _steps(tmp_path) == [1, 2, 3]
    assert json.loads((tmp_path / "done.json").read_text()) == result
    _same_metrics(tmp_path, folder)


def test_a_run_without_a_usable_checkpoint_exits_2(runs, tmp_path, capsys):
    folder, _, _ = runs["hip"]
    copy = tmp_path / "run"
    shutil.copytree(folder, copy)
    (copy / "done.json").unlink()
    for step in _steps(copy):
        shutil.rmtree(copy / "checkpoints" / str(step) / "state")
    with pytest.warns(UserWarning), pytest.raises(SystemExit) as exit_:
        run_command.main(["--exp", EXP, "--seeds", str(SEEDS), "--preset", "tiny", "--out",
                          str(copy), "--no-progress"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.startswith("error: no usable checkpoint in "), err
    assert "delete" in err and not (copy / "run.lock").exists()


def test_evaluate_on_the_fixed_set_gives_the_logged_returns(runs, tmp_path, capsys):
    """``python -m hip_jax.evaluate`` on a finished run's newest checkpoint and its fixed
    evaluation set: the same episodes with the keys of the run's own last evaluation (from the
    checkpoint before it), so every seed's mean return and its return per skill are the ones
    the last ``metrics.jsonl`` record logged."""
    import csv

    from hip_jax.cli import evaluate

    folder, _, config = runs["hip"]
    out = tmp_path / "eval"
    assert evaluate.main([str(folder), "--out", str(out)]) == 0
    assert "the run's own evaluation keys" in capsys.readouterr().out
    with open(out / "evaluation.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == SEEDS * config.train.eval_episodes
    for s in range(SEEDS):
        logged = read_metrics(folder / f"seed_{s}" / "metrics.jsonl")[-1]
        mine = [r for r in rows if int(r["seed"]) == s]
        returns = np.asarray([float(r["returns"]) for r in mine])
        np.testing.assert_allclose(returns.mean(), logged["eval_return"], rtol=1e-6)
        for skill in ("swingup", "spin"):
            level = [float(r["returns"]) for r in mine if r["task"] == skill]
            np.testing.assert_allclose(np.mean(level), logged[f"eval_return[{skill}]"],
                                       rtol=1e-6)
        still = np.mean([float(r["still"]) for r in mine])
        np.testing.assert_allclose(still, logged["eval_return_still"], rtol=1e-6)
