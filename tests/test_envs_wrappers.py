"""The batched wrapper: action repeat, episode length in agent steps, auto_reset=False, inter.

One compiled program: HalfCheetah with every family, ``inter`` schedule, 8 environments, action
repeat 3, no auto-reset. It also runs HalfCheetah's 1000-step test at the range limits (Hopper's
and Walker2d's are in ``test_envs_locomotion.py``). Auto-reset is tested in
``test_envs_perturbations.py``.
"""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import limit_params

from hip_jax import envs
from hip_jax.envs.perturbations import FAMILIES

R = 3


@pytest.fixture(scope="module")
def wrapped():
    env = envs.make("halfcheetah", FAMILIES, schedule="inter")
    benv = envs.wrap(env, 8, action_repeat=R, auto_reset=False)
    return env, benv, jax.jit(benv.reset), jax.jit(benv.step)


def test_bad_wrapper_arguments():
    env = envs.make("hopper")
    for kwargs in ({"num_envs": 0}, {"num_envs": 2.0}, {"num_envs": ()}, {"num_envs": (4, -1)},
                   {"num_envs": 4, "action_repeat": 0}, {"num_envs": 4, "auto_reset": "yes"}):
        with pytest.raises(ValueError, match="is invalid: allowed"):
            envs.wrap(env, **kwargs)
    benv = envs.wrap(env, (2, 3), action_repeat=2)
    assert benv.batch_shape == (2, 3) and benv.num_envs == 6
    assert benv.episode_length == 500 and benv.dt == pytest.approx(0.016)
    state = jax.eval_shape(benv.reset, jax.random.PRNGKey(0))
    assert state.obs.shape == (2, 3, 11) and state.info["last_obs"].shape == (2, 3, 11)
    out = jax.eval_shape(benv.step, state, jax.ShapeDtypeStruct((2, 3, 3), jnp.float32))
    assert out.obs.shape == (2, 3, 11) and out.info["first"].shape == (2, 3)


def test_action_repeat_sums_rewards_and_inter_values_differ_across_episodes(wrapped):
    env, benv, reset, step = wrapped
    s1, s2 = reset(jax.random.PRNGKey(1)), reset(jax.random.PRNGKey(2))
    t1, t2 = np.asarray(s1.info["task"]), np.asarray(s2.info["task"])
    assert np.all(np.any(t1 != t2, axis=1)) and len({tuple(t) for t in t1}) == 8
    # target velocity 100: each repeat's reward is v_k - 100 - ctrl, the sum telescopes
    state = s1.replace(params={**s1.params, "target_velocity": jnp.full((8,), 100.0)})
    action = jax.random.uniform(jax.random.PRNGKey(3), (8, 6), minval=-1, maxval=1)
    out = step(state, action)
    x0, x1 = np.asarray(state.data.qpos[:, 0]), np.asarray(out.data.qpos[:, 0])
    ctrl = 0.1 * np.sum(np.asarray(action) ** 2, axis=1)
    expected = (x1 - x0) / env.dt - R * 100.0 - R * ctrl
    np.testing.assert_allclose(np.asarray(out.reward), expected, rtol=1e-5, atol=1e-3)
    np.testing.assert_array_equal(np.asarray(out.step), R)
    np.testing.assert_array_equal(np.asarray(out.info["last_obs"]), np.asarray(out.obs))
    np.testing.assert_array_equal(np.asarray(out.info["first"]), 0.0)


def test_limits_1000_steps_truncation_and_freeze(wrapped):
    """1000 environment steps at the range limits: no NaN; the values stay (inter); the episode
    lasts ceil(1000 / 3) = 334 agent steps, then the environments are frozen."""
    env, benv, reset, step = wrapped
    assert benv.episode_length == 334
    params = limit_params(env)  # the same limits as the locomotion test
    state = reset(jax.random.PRNGKey(4)).replace(params=params)
    keys = jax.random.split(jax.random.PRNGKey(5), benv.episode_length + 1)
    for t, k in enumerate(keys[:-1]):
        state = step(state, jax.random.uniform(k, (8, 6), minval=-1, maxval=1))
        if t % 37 == 0 or t >= 332:
            s = jax.tree.map(np.asarray, state)
            assert np.all(np.isfinite(s.obs)) and np.all(np.isfinite(s.reward))
            assert np.all(np.isfinite(s.data.qpos)) and np.all(s.info["nan"] == 0)
            np.testing.assert_array_equal(s.truncated, float(t == 333))
            np.testing.assert_array_equal(s.step, min(R * (t + 1), 1000))
            for f in params:
                np.testing.assert_array_equal(s.params[f], np.asarray(params[f]))
    assert np.all(np.isfinite(np.asarray(state.data.qvel)))
    frozen = step(state, jax.random.uniform(keys[-1], (8, 6), minval=-1, maxval=1))
    chex.assert_trees_all_equal(frozen.data, state.data)
    np.testing.assert_array_equal(np.asarray(frozen.reward), 0.0)
    np.testing.assert_array_equal(np.asarray(frozen.truncated), 1.0)
    np.testing.assert_array_equal(np.asarray(frozen.step), 1000)


def test_wrong_action_shape_raises():
    env = envs.make("hopper")
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))  # traces, compiles nothing
    with pytest.raises(ValueError, match=r"shape \(6,\).*\(3,\)"):
        jax.eval_shape(env.step, state, jax.ShapeDtypeStruct((6,), jnp.float32))
    benv = envs.wrap(env, 4, action_repeat=2)
    bstate = jax.eval_shape(benv.reset, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"shape \(3,\).*\(4, 3\)"):
        jax.eval_shape(benv.step, bstate, jax.ShapeDtypeStruct((3,), jnp.float32))
