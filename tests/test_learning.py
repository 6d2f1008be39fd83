"""A short learning run must beat a random policy by a clear margin (issues 4 and 11).

HiP-Dreamer with the ``smoke`` preset (4 environments per seed, small networks, episodes of 500
environment steps, 25 updates per environment and 500-step epoch) on HalfCheetah-v5 running
forwards, 2 seeds vmapped: a uniformly random policy scores about -100 per episode (control
cost, no progress). After the preset's 40k environment steps (the run `make run` does) the mean
evaluation return over the seeds must beat it by 150. (Measured on 2 CPU cores, seeds 0 and 1 at
40k: episode-based protocol (commit 5308743) 186 and 269, mean 227; step-counted protocol
(2026-12-15) 517 and 751, mean 634; with ``agent.compute_dtype=bfloat16`` -65 and 603, mean 269.)
"""

from __future__ import annotations

import numpy as np
from conftest import random_policy, smoke_run

from hip_jax import experiments
from hip_jax.training.trainer import Trainer

OVERRIDES: list[str] = []  # the smoke preset as it is


def test_hip_dreamer_learns_to_run(tmp_path):
    result = smoke_run("halfcheetah", tmp_path, OVERRIDES)
    trainer = Trainer(experiments.build("halfcheetah", "hip", "smoke", OVERRIDES))
    random_return, _ = random_policy(trainer)
    final = float(np.mean(result["done"]["final_eval_return"]))
    assert random_return < 0.0
    assert final > random_return + 150.0, (final, random_return)
