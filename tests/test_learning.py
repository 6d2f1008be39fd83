"""A short learning run must beat a random policy by a clear margin (issue 4).

HiP-Dreamer with the ``smoke`` preset (4 environments, small networks, episodes of 500 environment
steps) on HalfCheetah-v5 running forwards: a uniformly random policy scores about -260 per
episode (control cost, no progress); after 30k environment steps the agent must run forwards.
"""

from __future__ import annotations

import jax
import numpy as np

from hip_jax import experiments
from hip_jax.runner import Run


def test_hip_dreamer_learns_to_run(tmp_path):
    config = experiments.build("halfcheetah", "hip", "smoke", ["train.env_steps=30000"])
    run = Run(config, 1, tmp_path, progress=False)
    result = run.execute()
    trainer = run.trainer
    # The random policy on the same evaluation batch (same environments, same episode length).
    state = jax.jit(trainer.init)(jax.random.key(0))
    _, random_returns, _ = jax.jit(
        lambda k: trainer.rollout(state.agent, k, "eval", "random"))(jax.random.key(1))
    random_return = float(np.mean(random_returns))
    final = result["final_eval_return"][0]
    assert random_return < 0.0
    assert final > random_return + 150.0, (final, random_return)
