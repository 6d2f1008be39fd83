"""Hopper learns under the step-counted protocol: a robot that falls and ends its
episode, where the episode-based protocol with its random initial context could not learn.

HiP-Dreamer, the ``smoke`` preset (4 environments per seed, small networks, 500-step episodes,
40k environment steps, 25 updates per environment and 500-step epoch) with Dreamer v1's
continuation model (``agent.pcont=true``), 2 seeds vmapped. A uniformly random policy on the
same evaluation batch (4 episodes) falls after 47.5 environment steps on average, with a return
of 55.4 (healthy reward 1 per step, plus forward progress).

Measured on 2 CPU cores (2026-12-15, seeds 0 and 1, final evaluation of 4 episodes each at 40k
steps), in the clean-clone `make test` with the default MJX solver settings (Hopper 4/2): returns
88 and 156 (mean 122.2), lengths 49.5 and 110 environment steps (mean 79.8); at Gymnasium's 100/50
the same seeds gave 88 and 130 (lengths 49.5 and 67). The same run without ``pcont`` ended at 85
and 6 (lengths 48 and 8.5): its imagination discounts past a fall as if the episode went on.
The test asks for the mean final return to beat the random policy's by 40 (measured gap 67) and
the mean final length to beat it by 15 environment steps (measured gap 32).

The bars against the spread of 4 seeds (seeds 0-3 vmapped in one run, which
computes other numbers than the 2-seed run, 2026-12-16, this machine): final returns 94, 511,
165 and 209, lengths 62, 374, 129 and 94 environment steps (standing still on the same
episodes: 136.7). The worst pair of those seeds averages 129.5 (bar 95.4) and 78 steps (bar
62.5), so a machine whose numerics pick any two of these seeds still passes.
"""

from __future__ import annotations

import numpy as np
from conftest import random_policy, smoke_run

from hip_jax import experiments
from hip_jax.training.trainer import Trainer

OVERRIDES = ["agent.pcont=true"]  # the registry's setting for Hopper: results/pcont-per-robot/


def test_hip_dreamer_hopper_learns_to_stay_up(tmp_path):
    result = smoke_run("hopper", tmp_path, OVERRIDES)
    trainer = Trainer(experiments.build("hopper", "hip", "smoke", OVERRIDES))
    random_return, random_length = random_policy(trainer)
    finals = [log[-1] for log in result["logs"]]
    assert all(rec["env_steps"] == trainer.config.train.env_steps for rec in finals)
    final_return = float(np.mean([rec["eval_return"] for rec in finals]))
    final_length = float(np.mean([rec["eval_length"] for rec in finals]))
    print(f"hopper smoke: final return {final_return:.1f} (random {random_return:.1f}), "
          f"length {final_length:.1f} env steps (random {random_length:.1f})")
    assert random_length < 100.0  # the random policy falls long before the 500-step limit
    assert final_return > random_return + 40.0, (final_return, random_return)
    assert final_length > random_length + 15.0, (final_length, random_length)
