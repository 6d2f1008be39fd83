"""Test-wide setup: JAX's persistent compilation cache, so repeated runs skip recompilation; the
longest test files first, so that `make test`'s xdist workers (whole files each) start on them
and finish together; and the helpers several test files share: the learning tests' smoke run
under a watchdog and random policy, the agent tests' random batch, the wrapper and locomotion
tests' parameters at the range limits."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hip_jax
from hip_jax import run_folder
from hip_jax.config import AgentConfig
from hip_jax.training import replay

hip_jax.enable_compilation_cache()

# measured in a clean-clone `make test` with an empty compilation cache (3 workers, 2 cores,
# AMD EPYC, 2026-12-21, 62 min 20 s of tests): Hopper learning 1,869 s, HalfCheetah learning
# 1,206 s, sharding 839 s, the runner file about 2,500 s in all (its longest test 574 s);
# every other test is under six minutes
LONGEST_FIRST = ("test_learning_hopper.py", "test_runner.py", "test_learning.py",
                 "test_sharding.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONGEST_FIRST)))  # stable


def smoke_run(exp: str, out: Path, overrides: list[str], agent: str = "hip",
              seeds: int = 2) -> dict:
    """``python -m hip_jax.run`` on the smoke preset in a subprocess under a watchdog: the final
    evaluation of every seed (``done.json``) and the metrics of every seed.

    The seed-vmapped initialisation used to deadlock jaxlib's CPU thread pool now and then (two
    batched LAPACK QRs at once; fixed, NOTES.md): a run that makes no progress for 10 minutes is
    killed and the test fails with that message instead of stalling the whole suite. The first
    record may take 20 minutes: it waits for the compilation of the run's programs, which on the
    two CI cores shared by three test workers took 10 minutes once (2026-12-15).
    """
    args = [sys.executable, "-m", "hip_jax.run", "--exp", exp, "--agent", agent, "--preset",
            "smoke", "--seeds", str(seeds), "--out", str(out), "--no-progress", *overrides]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    metrics = run_folder.metrics_path(out, 0)
    last, lines = time.time(), 0
    while proc.poll() is None:
        time.sleep(2.0)
        now = len(metrics.read_text().splitlines()) if metrics.exists() else 0
        if now != lines:
            last, lines = time.time(), now
        patience = 600 if lines else 1200
        if time.time() - last > patience:
            proc.kill()
            proc.wait()
            pytest.fail(f"training hung: no progress for {patience // 60} minutes after {lines} "
                        "epochs (a CPU thread-pool deadlock? see NOTES.md, 'The CPU hang')")
    assert proc.returncode == 0, proc.stderr.read()[-3000:]
    logs = [run_folder.read_metrics(run_folder.metrics_path(out, s)) for s in range(seeds)]
    return dict(done=run_folder.read_json(out, run_folder.DONE), logs=logs)


def random_policy(trainer, key: int = 1) -> tuple[float, float]:
    """Mean return and length (env steps) of a uniformly random policy on the trainer's
    evaluation batch (same environments, same episode length)."""
    returns, lengths = jax.jit(lambda k: trainer.run_episodes(
        None, k, trainer.config.train.eval_episodes, "random"))(jax.random.key(key))
    return float(np.mean(returns)), float(np.mean(lengths)) * trainer.config.env.action_repeat


# the agent tests' sizes: observation, action and task vector, and the tiny preset
OBS, A, K = 5, 2, 3
TINY = AgentConfig.preset("tiny")


def random_batch(key, b=TINY.batch_size, length=TINY.seq_len, n=TINY.context_size):
    """A replay batch of random sequences and contexts of the agent tests' sizes (the first
    context's three oldest transitions missing)."""
    ks = jax.random.split(key, 8)
    nrm = jax.random.normal
    return replay.Batch(
        obs=nrm(ks[0], (b, length, OBS)), action=jnp.tanh(nrm(ks[1], (b, length, A))),
        reward=nrm(ks[2], (b, length)), terminal=jnp.zeros((b, length)),
        task=jnp.broadcast_to(nrm(ks[3], (b, 1, K)), (b, length, K)),
        mask=jnp.ones((b, length)), ctx_obs=nrm(ks[4], (b, n, OBS)),
        ctx_action=jnp.tanh(nrm(ks[5], (b, n, A))), ctx_reward=nrm(ks[6], (b, n)),
        ctx_next_obs=nrm(ks[7], (b, n, OBS)), ctx_mask=jnp.ones((b, n)).at[0, :3].set(0.0))


def abs_sum(tree) -> float:
    """The sum of |x| over every leaf of a pytree (0.0 exactly when no gradient reached it)."""
    return sum(float(jnp.abs(x).sum()) for x in jax.tree_util.tree_leaves(tree))


def behavior_setup(n: int = 12):
    """The behaviour tests' tiny HiP-Dreamer (obs 5, action 2), its fresh state and ``n``
    random imagination starts with a random ``l``: ``(cfg, agent, state, start, task)``."""
    from hip_jax.model.agent import Agent
    from hip_jax.model.rssm import RSSMState

    agent = Agent(TINY, OBS, A)
    state = agent.init(jax.random.PRNGKey(0))
    ks = jax.random.split(jax.random.PRNGKey(1), 4)
    s, d = TINY.stoch_size, TINY.deter_size
    start = RSSMState(jax.random.normal(ks[0], (n, s)), jnp.ones((n, s)),
                      jax.random.normal(ks[1], (n, s)), jnp.tanh(jax.random.normal(ks[2], (n, d))))
    task = jax.random.normal(ks[3], (n, TINY.latent_task_size))
    return TINY, agent, state, start, task


def limit_params(env):
    """Env i puts one family at its range limits, the others nominal: wind -10 N on every
    component, then +-10 N with random signs; joint -20 / +20 Nm, mass 0.1 / 2.5 on every body,
    friction 0.1 / 3.9; target velocity -6 / +6 and a deactivated actuator (i % nu) throughout
    (neither adds force). Limits are taken one family at a time and wind +10 N on every
    component of every body is left out: such extremes (70 N up and forward on the 14 kg
    HalfCheetah; 0.1 of every mass under 10 N per body) throw the robot into a spin that diverges
    in float64 C MuJoCo too (its "unstable QACC" warning), which is physics, not a bug.
    """
    pert = env.perturbations
    out = {f: np.repeat(np.asarray(v)[None], 8, 0) for f, v in pert.nominal().items()}
    for i, f in enumerate(("wind", "wind", "joint", "joint", "mass", "mass", "friction",
                           "friction")):
        out[f][i] = pert.config.range(f)[i % 2]
    out["wind"][1] = np.where(np.random.default_rng(0).integers(0, 2, out["wind"][1].shape),
                              10.0, -10.0)
    out["target_velocity"][:] = np.resize(pert.config.range("target_velocity"), 8)
    out["actuator"][:] = np.eye(env.action_size)[np.arange(8) % env.action_size]
    return {f: jnp.asarray(v, jnp.float32) for f, v in out.items()}


def np_kl(m1, s1, m2, s2):
    """KL(N(m1, s1^2) || N(m2, s2^2)) of diagonal Gaussians in float64, summed over the last
    axis."""
    m1, s1, m2, s2 = (np.asarray(x, np.float64) for x in (m1, s1, m2, s2))
    return np.sum(np.log(s2 / s1) + (s1**2 + (m1 - m2) ** 2) / (2 * s2**2) - 0.5, -1)


def tiny(**kw):
    """The tiny preset with ``kw`` replaced."""
    return dataclasses.replace(TINY, **kw)
