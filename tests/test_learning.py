"""A short learning run must beat a random policy by a clear margin (issue 4).

HiP-Dreamer with the ``smoke`` preset (4 environments per seed, small networks, episodes of 500
environment steps) on HalfCheetah-v5 running forwards, 2 seeds vmapped: a uniformly random policy
scores about -100 per episode (control cost, no progress). After 30k environment steps the mean
evaluation return over the seeds must beat it by 150. (Measured on 2 CPU cores, seeds 0 and 1:
576 and -84 at 30k steps; the seeds learn at different speeds, seed 0 reached 1424 at 50k.)
"""

from __future__ import annotations

import jax
import numpy as np

from hip_jax import experiments
from hip_jax.runner import Run


def test_hip_dreamer_learns_to_run(tmp_path):
    config = experiments.build("halfcheetah", "hip", "smoke", ["train.env_steps=30000"])
    run = Run(config, 2, tmp_path, progress=False)
    result = run.execute()
    trainer = run.trainer
    # The random policy on the same evaluation batch (same environments, same episode length).
    _, random_returns, _ = jax.jit(
        lambda k: trainer.rollout(None, k, "eval", "random"))(jax.random.key(1))
    random_return = float(np.mean(random_returns))
    final = float(np.mean(result["final_eval_return"]))
    assert random_return < 0.0
    assert final > random_return + 150.0, (final, random_return)
