"""A short learning run must beat a random policy by a clear margin (issue 4).

HiP-Dreamer with the ``smoke`` preset (4 environments per seed, small networks, episodes of 500
environment steps) on HalfCheetah-v5 running forwards, 2 seeds vmapped: a uniformly random policy
scores about -100 per episode (control cost, no progress). After the preset's 40k environment
steps (the run `make run` does) the mean evaluation return over the seeds must beat it by 150.
(Measured on 2 CPU cores at commit 5308743, seeds 0 and 1: -246 and -196 at 6k steps, 67 and 86
at 30k, 186 and 269 at 40k, mean 227.)

The training runs in a subprocess under a watchdog: the seed-vmapped initialisation used to
deadlock jaxlib's CPU thread pool now and then (two batched LAPACK QRs at once; fixed, NOTES.md).
A run that makes no progress for 10 minutes is killed and the test fails with that message
instead of stalling the whole suite.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from hip_jax import experiments
from hip_jax.train import Trainer

OVERRIDES: list[str] = []  # the smoke preset as it is


def test_hip_dreamer_learns_to_run(tmp_path):
    args = [sys.executable, "-m", "hip_jax.run", "--exp", "halfcheetah", "--agent", "hip",
            "--preset", "smoke", "--seeds", "2", "--out", str(tmp_path), "--no-progress",
            *OVERRIDES]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    metrics = tmp_path / "seed_0" / "metrics.jsonl"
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
    result = json.loads((tmp_path / "done.json").read_text())
    trainer = Trainer(experiments.build("halfcheetah", "hip", "smoke", OVERRIDES))
    # The random policy on the same evaluation batch (same environments, same episode length).
    random_returns, _ = jax.jit(lambda k: trainer.run_episodes(
        None, k, trainer.config.train.eval_episodes, "random"))(jax.random.key(1))
    random_return = float(np.mean(random_returns))
    final = float(np.mean(result["final_eval_return"]))
    assert random_return < 0.0
    assert final > random_return + 150.0, (final, random_return)
