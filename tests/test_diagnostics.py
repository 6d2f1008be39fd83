"""Evaluation diagnostics (hip_jax.training.diagnostics) and the latent recording of a run.

The R^2 and metric definitions are checked on planted data; one tiny HiP-Dreamer run (the
trainer tests' shapes: pendulum_2, tiny preset, 2 seeds, so its programs are shared with
tests/test_runner.py through the persistent compilation cache) checks the logged metrics, the
recorded latents and the ``python -m hip_jax.latents`` command line. Vanilla and oracle are
only traced (``jax.eval_shape``), which compiles nothing.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib.image
import numpy as np
import pytest

from hip_jax import experiments
from hip_jax.report import latents
from hip_jax.runs.runner import Run
from hip_jax.training.diagnostics import (
    change_metrics,
    change_steps,
    evaluation_metrics,
    heldout_r2,
    linear_r2,
    solve_spd,
)
from hip_jax.training.trainer import Trainer

EXP = "pendulum_2"
SEEDS = 2
TASK_KEYS = {"task_r2", "task_r2_in_sample", "task_var_start", "task_var_mid", "task_var_end"}
CHANGE_KEYS = {"eval_reward_after_change", "eval_reward_rest", "eval_changes"}
INTRA = "halfcheetah_target_velocity_intra"
EVAL_KEYS = {"eval_return", "eval_return_std", "eval_return_still", "eval_length",
             "eval_reward_mse", "eval_action_abs"}


def read(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


# ------------------------------------------------------------------------------ planted data
def test_solve_spd_matches_numpy():
    rng = np.random.default_rng(0)
    m = rng.standard_normal((7, 7))
    a = m @ m.T + 0.5 * np.eye(7)
    b = rng.standard_normal((7, 3))
    got = np.asarray(solve_spd(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32)))
    np.testing.assert_allclose(got, np.linalg.solve(a, b), rtol=1e-3, atol=1e-4)


def _reference_r2(x, y):
    """Pooled R^2 of ordinary least squares with intercept (NumPy, float64)."""
    design = np.concatenate([x, np.ones((len(x), 1))], 1)
    beta = np.linalg.lstsq(design, y, rcond=None)[0]
    sse = ((y - design @ beta) ** 2).sum(0)
    sst = ((y - y.mean(0)) ** 2).sum(0)
    return 1.0 - sse.sum() / sst.sum()


def test_r2_on_planted_data():
    rng = np.random.default_rng(1)
    n, d, k = 2000, 8, 3
    x = rng.standard_normal((n, d)) * rng.uniform(0.1, 5.0, d) + rng.uniform(-3, 3, d)
    y = x @ rng.standard_normal((d, k)) + rng.standard_normal(k)
    ones = np.ones(n)
    r2 = lambda x, y, m=ones: float(linear_r2(jnp.asarray(x), jnp.asarray(y), jnp.asarray(m)))
    # an exact linear function of l (with an intercept) is fully explained
    assert abs(r2(x, y) - 1.0) < 1e-4
    # independent noise is not (in-sample R^2 of noise is about d / n)
    noise = rng.standard_normal((n, k))
    assert 0.0 <= r2(x, noise) < 0.1
    # partly explained: the ordinary least-squares value
    mixed = y + 2.0 * noise
    assert abs(r2(x, mixed) - _reference_r2(x, mixed)) < 1e-3
    # masked rows are ignored, whatever they hold (NaN included)
    mask = (rng.uniform(size=n) < 0.5).astype(np.float32)
    x_bad, y_bad = x.copy(), noise.copy()
    x_bad[mask == 0] = np.nan
    y_bad[mask == 0] = 1e6
    y_bad[mask > 0] = y[mask > 0]
    assert abs(r2(x_bad, y_bad, mask) - 1.0) < 1e-4
    keep = mask > 0
    x_mix = np.where(keep[:, None], x, np.nan)
    y_mix = np.where(keep[:, None], mixed, -7.0)
    assert abs(r2(x_mix, y_mix, mask) - _reference_r2(x[keep], mixed[keep])) < 1e-3
    # task dimensions that do not vary are left out; nothing varies: 0
    y_const = np.concatenate([y, np.full((n, 1), 3.0)], 1)
    assert abs(r2(x, y_const) - 1.0) < 1e-4
    assert r2(x, np.full((n, 2), 0.25)) == 0.0
    assert r2(x, np.zeros((n, 0))) == 0.0
    # constant or duplicated columns of l are harmless (the ridge)
    x_deg = np.concatenate([x, x[:, :1], np.full((n, 2), 1.5)], 1)
    assert abs(r2(x_deg, y) - 1.0) < 1e-4
    # jit- and vmap-safe, as inside the seed-vmapped evaluation
    batched = jax.jit(jax.vmap(linear_r2))(jnp.stack([x, x]), jnp.stack([y, noise]),
                                           jnp.stack([ones, ones]))
    assert abs(float(batched[0]) - 1.0) < 1e-4 and float(batched[1]) < 0.1


def _episodes(rng, per_episode, steps=40, jitter=0.05):
    """Rows ``[steps * E]`` (time-major, like a flattened trace) of ``x`` that is
    ``per_episode [E, D]`` plus small per-step noise, and their episode ids."""
    e, d = per_episode.shape
    x = per_episode[None] + jitter * rng.standard_normal((steps, e, d))
    return x.reshape(-1, d), np.tile(np.arange(e), steps)


def test_heldout_r2_on_planted_episodes():
    """A task drawn per episode: the in-sample fit explains any l that merely differs between
    episodes (8 episodes, 8 dimensions), the held-out fit only an l that tracks the task."""
    rng = np.random.default_rng(2)
    e, d, steps = 8, 8, 40
    task = rng.uniform(-6, 6, (e, 1))
    y = np.tile(task[None], (steps, 1, 1)).reshape(-1, 1)
    w = np.ones(len(y))
    planted, group = _episodes(rng, task @ rng.standard_normal((1, d)) + 1.0)
    noise, _ = _episodes(rng, rng.standard_normal((e, d)))
    f = lambda fn, x, *a: float(fn(jnp.asarray(x), jnp.asarray(y), jnp.asarray(w), *a))
    assert f(heldout_r2, planted, jnp.asarray(group), e) > 0.999
    assert f(linear_r2, noise) > 0.9  # the in-sample caveat
    assert f(heldout_r2, noise, jnp.asarray(group), e) < 0.1
    # a held-out episode is predicted by the others only: a row of it with NaN l elsewhere in
    # the mask-0 rows changes nothing; an episode that is all masked out is not predicted
    m = w.copy()
    m[group == 3] = 0.0
    bad = planted.copy()
    bad[group == 3] = np.nan
    keep = group != 3
    a = float(heldout_r2(jnp.asarray(bad), jnp.asarray(y), jnp.asarray(m), jnp.asarray(group), e))
    b = float(heldout_r2(jnp.asarray(planted[keep]), jnp.asarray(y[keep]), jnp.ones(keep.sum()),
                         jnp.asarray(np.where(group[keep] > 3, group[keep] - 1, group[keep])),
                         e - 1))
    assert abs(a - b) < 1e-5
    # the leave-one-out value of a fit with a single feature, against NumPy (float64)
    x1 = planted[:, :1] + 0.5 * rng.standard_normal((len(y), 1))
    press = 0.0
    for g in range(e):
        tr, te = group != g, group == g
        design = np.concatenate([x1[tr], np.ones((tr.sum(), 1))], 1)
        beta = np.linalg.lstsq(design, y[tr], rcond=None)[0]
        press += ((y[te] - np.concatenate([x1[te], np.ones((te.sum(), 1))], 1) @ beta) ** 2).sum()
    expected = 1.0 - press / ((y - y.mean()) ** 2).sum()
    got = float(heldout_r2(jnp.asarray(x1), jnp.asarray(y), jnp.asarray(w), jnp.asarray(group),
                           e, ridge=1e-7))
    assert abs(got - expected) < 1e-3


def test_metric_definitions_on_a_planted_trace():
    """Rewards arrive one step after the action: the prediction at step t is compared with the
    reward of step t - 1; steps after an episode's end and its first step are left out."""
    # T + 1 = 4 rows, 2 episodes: episode 0 runs 3 steps (row 3: past the time limit),
    # episode 1 ends after its first step
    alive = np.array([[1, 1], [1, 0], [1, 0], [0, 0]], np.float32)
    reward = np.array([[1.0, 5.0], [2.0, 0.0], [3.0, 0.0], [0.0, 0.0]], np.float32)
    pred = np.array([[np.nan, np.nan], [1.0, 5.0], [2.0, np.nan], [3.0, np.nan]], np.float32)
    var = np.broadcast_to(np.arange(1.0, 5.0)[:, None, None], (4, 2, 3)).astype(np.float32)
    task = np.array([[[1.0, 0.0]] * 2] * 4, np.float32)  # constant task: R^2 = 0
    trace = dict(alive=alive, reward=reward, reward_pred=pred, task_var=var, task=task,
                 task_input=np.where(alive[..., None] > 0, 0.5, np.nan).astype(np.float32))
    trace = {k: jnp.asarray(v) for k, v in trace.items()}
    m = {k: float(v) for k, v in evaluation_metrics(trace, "inferred", 2).items()}
    assert m["eval_reward_mse"] == 0.0  # every prediction of an arrived reward is exact
    assert m["task_var_start"] == 1.0
    assert m["task_var_mid"] == 1.5  # episode 0: step 1 (of 0..2); episode 1: step 0
    assert m["task_var_end"] == 2.0  # steps 2 and 0
    assert m["task_r2"] == 0.0 and m["task_r2_in_sample"] == 0.0
    off = dict(trace, reward_pred=trace["reward_pred"].at[3, 0].add(2.0))
    assert float(evaluation_metrics(off, "none", 2)["eval_reward_mse"]) == 4.0 / 4
    assert set(evaluation_metrics(trace, "none", 2)) == {"eval_reward_mse"}
    assert set(evaluation_metrics(trace, "oracle", 2)) == {"eval_reward_mse"}
    assert "task_r2" not in evaluation_metrics(trace, "inferred", 0)


def _changes_by_loops(task, alive, action_repeat, window):
    """The after-a-change split of ``change_metrics``, written with plain loops."""
    t_len, e_len = alive.shape
    after = np.zeros((t_len, e_len), bool)
    changes = 0
    for e in range(e_len):
        last = None
        for t in range(t_len):
            both = alive[t, e] and t > 0 and alive[t - 1, e]
            if both and (task[t, e] != task[t - 1, e]).any():
                last, changes = t, changes + 1
            recent = last is not None and (t - last) * action_repeat < window
            after[t, e] = bool(alive[t, e]) and recent
    return after, (alive > 0) & ~after, changes / e_len


def test_change_metrics_on_a_planted_intra_trace():
    """Steps within the window after a change of the task vector, against the rest: the reward
    per step and the held-out task R^2 of each part, checked against loops; a redraw equal to
    the old value is no change, and a dead step is neither part."""
    rng = np.random.default_rng(0)
    t_len, e_len, repeat, window = 12, 4, 2, 6  # the window: 3 agent steps
    levels = np.array([-1.5, 1.5], np.float32)
    task = np.zeros((t_len, e_len, 1), np.float32)
    for e in range(e_len):
        for seg in range(3):  # a redraw every 4 agent steps (period 8 env steps)
            task[seg * 4:(seg + 1) * 4, e, 0] = levels[rng.integers(2)]
    task[4:8, 0, 0] = -task[0, 0, 0]  # episode 0 changes at step 4 ...
    task[8:, 0, 0] = task[4, 0, 0]  # ... and not at step 8 (an equal redraw)
    alive = np.ones((t_len, e_len), np.float32)
    alive[10:, 3] = 0.0  # episode 3 ends after step 9
    reward = rng.normal(size=(t_len, e_len)).astype(np.float32)
    l_mean = (task + 0.3 * rng.normal(size=task.shape)).astype(np.float32)
    trace = {k: jnp.asarray(v) for k, v in dict(alive=alive, reward=reward, task=task,
                                                 task_input=l_mean).items()}
    changed, since = change_steps(trace["task"], trace["alive"])
    assert bool(changed[4, 0]) and not bool(changed[8, 0]) and int(since[6, 0]) == 2
    after, rest, changes = _changes_by_loops(task, alive, repeat, window)
    assert after[4:7, 0].all() and not after[7, 0] and not after[8:, 0].any()
    m = {k: float(v) for k, v in change_metrics(trace, repeat, "inferred", 1, window).items()}
    assert m["eval_changes"] == pytest.approx(changes)
    assert m["eval_reward_after_change"] == pytest.approx(reward[after].mean(), rel=1e-6)
    assert m["eval_reward_rest"] == pytest.approx(reward[rest].mean(), rel=1e-6)
    flat = lambda v: jnp.asarray(v.reshape((-1,) + v.shape[2:]))
    group = jnp.asarray(np.broadcast_to(np.arange(e_len), (t_len, e_len)).reshape(-1))
    for name, part in (("after_change", after), ("rest", rest)):
        expected = heldout_r2(flat(l_mean), flat(task), flat(part.astype(np.float32)), group,
                              e_len)
        assert m[f"task_r2_{name}"] == pytest.approx(float(expected), abs=1e-6)
    assert m["task_r2_rest"] > 0.5  # l tracks the planted task
    assert set(change_metrics(trace, repeat, "none", 1, window)) == {
        "eval_reward_after_change", "eval_reward_rest", "eval_changes"}
    constant = dict(trace, task=jnp.zeros_like(trace["task"]))
    m0 = change_metrics(constant, repeat, "inferred", 1, window)
    assert float(m0["eval_changes"]) == 0.0 and math.isnan(float(m0["eval_reward_after_change"]))
    assert float(m0["eval_reward_rest"]) == pytest.approx(reward[alive > 0].mean(), rel=1e-6)


# ------------------------------------------------------------------------------ a tiny run
def _eval_shape(name: str, agent: str) -> dict:
    trainer = Trainer(experiments.build(name, agent, "tiny"))
    keys = jax.random.split(jax.random.key(0), SEEDS)
    state = jax.eval_shape(jax.vmap(trainer.init), keys)
    return jax.eval_shape(jax.vmap(trainer.evaluate), state, keys)


@pytest.mark.parametrize("name, agent, extra", [
    (EXP, "vanilla", set()), (EXP, "oracle", set()), (EXP, "hip", TASK_KEYS),
    ("pendulum_swingup", "hip", TASK_KEYS - {"task_r2", "task_r2_in_sample"}),  # no task vector
    (INTRA, "vanilla", CHANGE_KEYS),  # intra-episode changes: the after-a-change split
    (INTRA, "hip", TASK_KEYS | CHANGE_KEYS | {"task_r2_after_change", "task_r2_rest"}),
])
def test_evaluation_keys_per_agent(name, agent, extra):
    shapes = _eval_shape(name, agent)
    assert set(shapes) == EVAL_KEYS | extra
    assert all(v.shape == (SEEDS,) for v in shapes.values())


@pytest.fixture(scope="module")
def hip_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("run_hip")
    config = experiments.build(EXP, "hip", "tiny")
    Run(config, SEEDS, folder, progress=False).execute()
    return folder, config


def test_every_evaluation_logs_the_diagnostics(hip_run):
    folder, config = hip_run
    for s in range(SEEDS):
        log = read(folder / f"seed_{s}" / "metrics.jsonl")
        evaluated = [r for r in log if r["eval_return"] is not None]
        assert [r["epoch"] for r in evaluated] == [2, 4, 5]
        for rec in log:
            for k in EVAL_KEYS | TASK_KEYS:
                assert k in rec
                if rec["eval_return"] is None:
                    assert rec[k] is None, (k, rec["epoch"])
                else:
                    assert isinstance(rec[k], float) and math.isfinite(rec[k]), (k, rec)
        for rec in evaluated:
            assert -1e-4 <= rec["task_r2_in_sample"] <= 1.0 + 1e-4
            assert rec["task_r2"] <= rec["task_r2_in_sample"] + 1e-3  # held out: can be < 0
            assert rec["eval_reward_mse"] >= 0.0
            # empty context at the first step: the prior; more transitions, less variance
            assert rec["task_var_start"] == pytest.approx(config.agent.task_prior_var)
            assert rec["task_var_end"] <= rec["task_var_start"]
            assert rec["task_var_mid"] <= rec["task_var_start"]


def test_recorded_latents(hip_run):
    folder, config = hip_run
    a = config.agent
    data = latents.load_latents(folder)
    trainer = Trainer(config)
    steps, episodes = trainer.episode_steps, config.train.eval_episodes
    n = SEEDS * episodes * steps  # pendulum never terminates: every step is valid
    assert data["h"].shape == (n, a.deter_size) and data["s"].shape == (n, a.stoch_size)
    assert data["h"].shape[1] + data["s"].shape[1] == a.stoch_size + a.deter_size
    assert data["l"].shape == (n, a.latent_task_size)
    assert data["task"].shape == (n, trainer.env.task_size)
    for k in ("seed", "episode", "step", "reward", "reward_pred", "task_id"):
        assert data[k].shape == (n,), k
    assert sorted(set(data["seed"].tolist())) == list(range(SEEDS))
    assert set(data["step"].tolist()) == set(range(steps))
    assert data["task_source"] == "inferred" and data["experiment"] == EXP
    assert tuple(data["task_names"]) == tuple(trainer.env.tasks)
    assert set(data["task_id"].tolist()) <= set(range(trainer.env.task_size))
    np.testing.assert_array_equal(data["task"][np.arange(n), data["task_id"]], 1.0)
    np.testing.assert_array_equal(data["task"].sum(-1), 1.0)
    for s in range(SEEDS):  # one skill per episode
        for e in range(episodes):
            rows = (data["seed"] == s) & (data["episode"] == e)
            assert rows.sum() == steps and len(set(data["task_id"][rows].tolist())) == 1
    first = data["step"] == 0
    assert np.all(data["reward"][first] == 0.0)  # no reward before the first action
    np.testing.assert_allclose(data["l"][first], a.task_prior_mean, atol=1e-6)  # the prior
    for k in ("h", "s", "l", "reward", "reward_pred"):
        assert np.all(np.isfinite(data[k])), k


def cli(*args):
    return subprocess.run([sys.executable, "-m", "hip_jax.latents", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


def test_latents_cli_draws_the_panels(hip_run, tmp_path):
    folder, _ = hip_run
    proc = cli(folder)
    assert proc.returncode == 0, proc.stderr[-3000:]
    image = matplotlib.image.imread(folder / "latents.png")
    assert image.shape[1] > 1.5 * image.shape[0]  # latent task space and latent state space
    assert np.std(image[..., :3]) > 0.05
    # another run's state space beside it (Figure 5): seed 1, into another file
    proc = cli(folder, folder, "--seed", "1", "--out", tmp_path / "both.png")
    assert proc.returncode == 0, proc.stderr[-3000:]
    both = matplotlib.image.imread(tmp_path / "both.png")
    assert both.shape[1] > 2.5 * both.shape[0]


def test_latents_recorded_from_the_last_checkpoint_are_the_finished_runs(hip_run, tmp_path):
    """``--record``: the latents of a run's newest checkpoint, as a stopped run would give them,
    equal those the finished run recorded at its end, array for array."""
    folder, _ = hip_run
    copy = tmp_path / "run"
    shutil.copytree(folder, copy)
    (copy / "latents.npz").unlink()
    (copy / "latents.png").unlink(missing_ok=True)
    proc = cli(copy, "--record")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (copy / "latents.png").exists()
    new, old = latents.load_latents(copy), latents.load_latents(folder)
    assert sorted(new) == sorted(old)
    for k in old:
        np.testing.assert_array_equal(new[k], old[k], err_msg=k)
    shutil.rmtree(copy / "checkpoints")
    proc = cli(copy, "--record")
    assert proc.returncode == 2 and "has no checkpoint" in proc.stderr, proc.stderr


def test_latents_cli_rejects_a_bad_run_folder(hip_run, tmp_path):
    folder, _ = hip_run
    for bad, needle in ((tmp_path, "has no latents.npz"), (tmp_path / "nope", "does not exist")):
        proc = cli(bad)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.startswith("error: ") and needle in proc.stderr, proc.stderr
        assert "Traceback" not in proc.stderr
    (tmp_path / "latents.npz").write_text("not an npz")
    proc = cli(tmp_path)
    assert proc.returncode == 2 and "not a readable latents file" in proc.stderr, proc.stderr
    proc = cli(folder, "--seed", "7")
    assert proc.returncode == 2 and "no seed 7" in proc.stderr, proc.stderr


def test_save_latents_without_a_task_vector(tmp_path):
    """A vanilla run on a stationary environment: no ``l``, no task id, coloured by episode."""
    rng = np.random.default_rng(2)
    s, e, t = 2, 3, 12
    valid = np.ones((s, e, t), np.float32)
    valid[0, 1, 5:] = 0.0  # an episode that ended early
    record = dict(valid=valid, h=rng.standard_normal((s, e, t, 6)),
                  s=rng.standard_normal((s, e, t, 3)), task=np.zeros((s, e, t, 0)),
                  reward=rng.standard_normal((s, e, t)), reward_pred=rng.standard_normal((s, e, t)))
    latents.save_latents(tmp_path / "latents.npz", record, [4, 5], "none", "halfcheetah",
                         "halfcheetah")
    data = latents.load_latents(tmp_path)
    assert data["h"].shape == (s * e * t - 7, 6) and "l" not in data and "task_id" not in data
    assert data["seed"].tolist().count(4) == e * t - 7
    out = latents.figure_from_runs([tmp_path], perplexity=5.0)
    assert matplotlib.image.imread(out).shape[0] > 100
