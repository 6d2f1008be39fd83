"""The trainer (hip_jax.training.trainer) on the experiments the end-to-end tests do not compile:
each traces through init and chunk (``jax.eval_shape``, nothing compiled)."""

import jax
import pytest

from hip_jax import experiments
from hip_jax.runs.runner import seed_keys
from hip_jax.training.trainer import Trainer


@pytest.mark.parametrize("name, agent", [
    ("hopper_mass_intra", "oracle"), ("halfcheetah_wind+target_velocity_inter", "oracle"),
])
def test_representative_experiments_trace_through_the_trainer(name, agent):
    """Perturbed locomotion (a terminating robot with mass changes; a combination of a
    dynamics and an objective change) traces through init and chunk with its oracle task
    vector. The compiled representatives are pendulum_2 above (DMC multi-task) and HalfCheetah in
    the learning test; every registry entry builds its config and env in test_experiments."""
    trainer = Trainer(experiments.build(name, agent, "tiny"))
    keys = seed_keys(2)
    state = jax.eval_shape(jax.vmap(trainer.init), keys)
    state, metrics = jax.eval_shape(jax.vmap(trainer.chunk), state)
    assert metrics["eval"]["eval_return"].shape == (2,)
    assert metrics["epochs"]["model_loss"].shape == (2, trainer.config.train.eval_every)
    assert state.buffer.task.shape[-1] == trainer.env.task_size > 0
