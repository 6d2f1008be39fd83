"""Test-wide setup: JAX's persistent compilation cache, so repeated runs skip recompilation; the
longest test files first, so that `make test`'s xdist workers (whole files each) start on them
and finish together; and the helper of the learning tests (a smoke run under a watchdog)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

import hip_jax

hip_jax.enable_compilation_cache()

# measured in a clean-clone `make test` with an empty compilation cache (3 workers, 2 cores,
# 2026-12-15, 31 min 49 s of tests): Hopper learning 1,277 s, HalfCheetah learning 883 s,
# sharding 520 s, the trainer file's fixture 500 s; every other test is under four minutes
LONGEST_FIRST = ("test_learning_hopper.py", "test_train.py", "test_learning.py",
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
    killed and the test fails with that message instead of stalling the whole suite.
    """
    args = [sys.executable, "-m", "hip_jax.run", "--exp", exp, "--agent", agent, "--preset",
            "smoke", "--seeds", str(seeds), "--out", str(out), "--no-progress", *overrides]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    metrics = out / "seed_0" / "metrics.jsonl"
    last, lines = time.time(), 0
    while proc.poll() is None:
        time.sleep(2.0)
        now = len(metrics.read_text().splitlines()) if metrics.exists() else 0
        if now != lines:
            last, lines = time.time(), now
        if time.time() - last > 600:
            proc.kill()
            proc.wait()
            pytest.fail(f"training hung: no progress for 10 minutes after {lines} epochs "
                        "(a CPU thread-pool deadlock? see NOTES.md, 'The CPU hang')")
    assert proc.returncode == 0, proc.stderr.read()[-3000:]
    logs = [[json.loads(ln) for ln in (out / f"seed_{s}" / "metrics.jsonl").read_text()
             .splitlines() if ln.strip()] for s in range(seeds)]
    return dict(done=json.loads((out / "done.json").read_text()), logs=logs)


def random_policy(trainer, key: int = 1) -> tuple[float, float]:
    """Mean return and length (env steps) of a uniformly random policy on the trainer's
    evaluation batch (same environments, same episode length)."""
    returns, lengths = jax.jit(lambda k: trainer.run_episodes(
        None, k, trainer.config.train.eval_episodes, "random"))(jax.random.key(key))
    return float(np.mean(returns)), float(np.mean(lengths)) * trainer.config.env.action_repeat
