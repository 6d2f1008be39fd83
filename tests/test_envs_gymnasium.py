"""The Gymnasium interface (``hip_jax.interfaces.gymnasium_vector_env``, ``gymnasium_env``):
NumPy in and out, Gymnasium 1.x's next-step autoreset, ``check_env``, and the native environment's
numbers for the same seeds and actions.

The pair entry (target 0 or 2 m/s) with 5-step episodes; 4 compiled programs (each
interface's reset and step) and the native references'.
"""

import warnings

import chex
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

from hip_jax import envs, interfaces

PAIR = "halfcheetah_target_velocity_pair_inter"
N, T = 4, 5


def test_vector_env_is_the_native_batched_env_with_next_step_autoreset():
    """Same seed, same actions: the vector environment's observations, rewards, flags and
    tasks are those of ``hip_jax.envs.wrap`` (auto-reset), with Gymnasium's extra call per
    episode end: it returns the new episode's first observation, reward 0, both flags False,
    and ignores its action."""
    vec = interfaces.gymnasium_vector_env(PAIR, N, episode_length=T)
    assert isinstance(vec, gym.vector.VectorEnv)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert vec.single_observation_space.shape == (17,) and vec.action_space.shape == (N, 6)
    np.testing.assert_array_equal(vec.single_action_space.low, -1.0)
    native = envs.wrap(vec.native, N)
    native_reset, native_step = jax.jit(native.reset), jax.jit(native.step)

    obs, info = vec.reset(seed=3)
    ref = native_reset(jax.random.PRNGKey(3))
    chex.assert_trees_all_close((obs, info["task"]), (ref.obs, ref.info["task"]))
    assert obs.dtype == np.float32 and obs in vec.observation_space and info["_task"].all()
    actions = np.random.default_rng(0).uniform(-1, 1, (T + 3, N, 6)).astype(np.float32)
    for t, action in enumerate(actions):
        obs, reward, terminated, truncated, info = vec.step(action)
        if t == T:  # the call after the episode end: the native wrapper's reset, reward 0
            expected = (ref.obs, np.zeros(N), np.zeros(N, bool), np.zeros(N, bool),
                        ref.info["task"])
        else:  # at the episode end the native wrapper has already reset: last_obs is ours
            ref = native_step(ref, action)
            expected = (ref.info["last_obs"], ref.reward, ref.done > 0, ref.truncated > 0,
                        ref.info["step_task"] if t == T - 1 else ref.info["task"])
        chex.assert_trees_all_close((obs, reward, terminated, truncated, info["task"]),
                                    expected, rtol=1e-6, atol=1e-6)
        assert isinstance(obs, np.ndarray) and reward.dtype == np.float64
        np.testing.assert_array_equal(truncated, t == T - 1)
    seeded = vec.reset(seed=[5, 6, 7, 8])[0]  # one seed per environment: PRNGKey(seed)
    single = jax.jit(jax.vmap(vec.native.reset))(jnp.stack([jax.random.PRNGKey(s)
                                                            for s in (5, 6, 7, 8)]))
    chex.assert_trees_all_close(seeded, single.obs)
    with pytest.raises(ValueError, match="expected"):
        vec.step(actions[0, :2])
    vec.close()


def test_single_env_passes_check_env_and_is_the_native_env():
    env = interfaces.gymnasium_env(PAIR, task_in_obs=True, episode_length=T)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    # what check_env also says of Gymnasium's own MuJoCo environments: unbounded observations
    # (Box(-inf, inf), as theirs) and no render modes to test without a registered spec
    expected = ("minimum value is -infinity", "maximum value is infinity", "render modes")
    messages = [str(w.message) for w in caught]
    assert all(any(e in m for e in expected) for m in messages), messages
    assert env.observation_space.shape == (18,)  # the target velocity appended

    native_reset, native_step = jax.jit(env.native.reset), jax.jit(env.native.step)
    obs, info = env.reset(seed=11)
    ref = native_reset(jax.random.PRNGKey(11))
    with_task = lambda s: jnp.concatenate([s.obs, s.info["task"]])
    chex.assert_trees_all_close((obs, info["task"]), (with_task(ref), ref.info["task"]))
    assert info["task"][0] in (0.0, 2.0)
    rng = np.random.default_rng(1)
    for t in range(T):
        action = rng.uniform(-1, 1, 6).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        ref = native_step(ref, action)
        chex.assert_trees_all_close((obs, reward, info["task"], info["x_velocity"]),
                                    (with_task(ref), ref.reward, ref.info["task"],
                                     ref.info["x_velocity"]), rtol=1e-6, atol=1e-6)
        assert isinstance(reward, float) and terminated is False and truncated is (t == T - 1)
