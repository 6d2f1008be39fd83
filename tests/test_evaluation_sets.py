"""Fixed evaluation sets and the standing-still reference.

Reduced task sets (``levels``), the spread of an evaluation set over the task space
(``Perturbations.spread``, ``Env.reset_evaluation``), the trainer's fixed evaluation episodes
(the same for every seed and every evaluation, whatever the key) and the zero-action rollout
that ``eval_return_still`` reports; the configuration checks of the new fields.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hip_jax import experiments
from hip_jax.config import EnvConfig, TrainConfig
from hip_jax.envs import locomotion
from hip_jax.envs.perturbations import Perturbations, parse_config
from hip_jax.training.trainer import Trainer

PAIR = "halfcheetah_target_velocity_pair_inter"


def _perturbations(name="halfcheetah", families=("target_velocity",), **kw):
    m = mujoco.MjModel.from_xml_path(locomotion.asset_path(locomotion.ROBOTS[name].xml))
    return Perturbations(parse_config(families, "inter", **kw), m,
                         feet=locomotion.ROBOTS[name].feet)


def test_levels_draw_only_the_evenly_spaced_values():
    pert = _perturbations(families=("wind", "target_velocity"), levels=3,
                          target_velocity=(-1.0, 3.0), wind=(0.0, 4.0))
    p = jax.jit(jax.vmap(pert.sample))(jax.random.split(jax.random.PRNGKey(0), 3000))
    tv, wind = np.asarray(p["target_velocity"]), np.asarray(p["wind"])
    np.testing.assert_array_equal(np.unique(tv), [-1.0, 1.0, 3.0])
    np.testing.assert_allclose(np.bincount(((tv + 1) / 2).astype(int)) / 3000, 1 / 3, atol=0.03)
    np.testing.assert_array_equal(np.unique(wind), [0.0, 2.0, 4.0])  # every component
    continuous = _perturbations(target_velocity=(-1.0, 3.0))
    draws = np.asarray(jax.vmap(continuous.sample)(
        jax.random.split(jax.random.PRNGKey(0), 100))["target_velocity"])
    assert np.unique(draws).size == 100


@pytest.mark.parametrize("levels", [1, -1, 2.0, True])
def test_bad_levels_are_rejected(levels):
    with pytest.raises(ValueError, match="levels"):
        parse_config(("target_velocity",), "inter", levels=levels)


def test_spread_covers_the_range():
    key = jax.random.PRNGKey(5)
    index = jnp.arange(8)
    cont = _perturbations(target_velocity=(-6.0, 6.0))
    tv = np.asarray(jax.vmap(lambda i: cont.spread(key, i, 8))(index)["target_velocity"])
    np.testing.assert_allclose(tv, -6.0 + 12.0 * (np.arange(8) + 0.5) / 8, rtol=1e-6)
    pair = _perturbations(target_velocity=(0.0, 2.0), levels=2)
    tv = np.asarray(jax.vmap(lambda i: pair.spread(key, i, 8))(index)["target_velocity"])
    np.testing.assert_array_equal(tv, [0.0, 2.0] * 4)
    act = _perturbations("hopper", ("actuator", "mass"))
    p = jax.vmap(lambda i: act.spread(key, i, 8))(index)
    np.testing.assert_array_equal(np.argmax(np.asarray(p["actuator"]), -1), np.arange(8) % 3)
    # the vector-valued families come from the key, as at a reset
    np.testing.assert_array_equal(np.asarray(p["mass"][0]), np.asarray(act.sample(key)["mass"]))


def test_dmc_evaluation_set_plays_every_task():
    from hip_jax import envs

    env = envs.make("pendulum_2")
    states = jax.vmap(lambda i: env.reset_evaluation(jax.random.PRNGKey(0), i, 4))(jnp.arange(4))
    np.testing.assert_array_equal(np.asarray(states.params["task"]), [0, 1, 0, 1])


@pytest.fixture(scope="module")
def pair_trainer():
    config = experiments.build(PAIR, "hip", "tiny", ["train.eval_episodes=4"])
    return Trainer(config)


def test_fixed_evaluation_episodes_ignore_the_key(pair_trainer):
    starts = jax.jit(lambda k: pair_trainer.evaluation_starts(k, 4, "fixed"))
    a, b = starts(jax.random.key(0)), starts(jax.random.key(1))
    np.testing.assert_array_equal(np.asarray(a.info["task"])[:, 0], [0.0, 2.0, 0.0, 2.0])
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        if jnp.issubdtype(x.dtype, jnp.number):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # seed-vmapped (the trainer's use): every seed gets the same set
    both = jax.jit(jax.vmap(lambda k: pair_trainer.evaluation_starts(k, 4, "fixed").obs))(
        jax.random.split(jax.random.key(2), 2))
    np.testing.assert_array_equal(np.asarray(both[0]), np.asarray(a.obs))
    np.testing.assert_array_equal(np.asarray(both[1]), np.asarray(a.obs))
    rand = jax.jit(lambda k: pair_trainer.evaluation_starts(k, 4, "random").obs)
    assert not np.array_equal(np.asarray(rand(jax.random.key(0))),
                              np.asarray(rand(jax.random.key(1))))
    with pytest.raises(ValueError, match="num=3"):
        pair_trainer.evaluation_starts(jax.random.key(0), 3, "fixed")


def test_standing_still_reference(pair_trainer):
    """Zero actions: no control cost, and the cheetah barely moves, so an episode scores about
    -|target| per environment step (40 steps of the tiny preset)."""
    ret, length = jax.jit(lambda k: pair_trainer.run_episodes(None, k, 4, "still",
                                                              tasks="fixed"))(jax.random.key(0))
    ret = np.asarray(ret)
    np.testing.assert_array_equal(np.asarray(length), 20)  # agent steps (action repeat 2)
    np.testing.assert_allclose(ret[[0, 2]], 0.0, atol=4.0)
    np.testing.assert_allclose(ret[[1, 3]], -80.0, atol=4.0)
    with pytest.raises(ValueError, match="trace=True"):
        pair_trainer.run_episodes(None, jax.random.key(0), 4, "still", trace=True)


def test_new_fields_are_validated():
    with pytest.raises(ValueError, match="eval_tasks"):
        TrainConfig(eval_tasks="grid")
    with pytest.raises(ValueError, match="levels"):
        EnvConfig(levels=1)
    with pytest.raises(ValueError, match="levels"):
        experiments.build(PAIR, "hip", "tiny", ["env.levels=x"])
    config = experiments.build(PAIR, "hip", "tiny", ["train.eval_tasks=random", "levels=3"])
    assert config.train.eval_tasks == "random" and config.env.levels == 3
    assert experiments.build(PAIR, "hip", "smoke").env.ranges == (("target_velocity",
                                                                  (0.0, 2.0)),)
