"""The Brax interface (``hip_jax.interfaces.brax_env``): a ``brax.envs.Env`` for every name, and
under Brax's own training wrapper, jitted, the native batched environment's episodes.

One configuration compiles (4 programs): the pair entry (target 0 or 2 m/s) with an ``intra``
schedule of period 3 and 5-step episodes, so that 8 steps cross a task change within the
episode and an auto-reset.
"""

import brax.envs
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training

from hip_jax import envs, experiments, interfaces
from hip_jax.interfaces import named
from hip_jax.interfaces.brax_interface import BraxEnv

PAIR = "halfcheetah_target_velocity_pair_inter"
N, T, STEPS = 4, 5, 8


@pytest.fixture(scope="module")
def pair():
    return interfaces.brax_env(PAIR, task_in_obs=True, schedule="intra", period=3, episode_length=T)


def test_every_name_is_a_brax_env_of_the_native_sizes():
    """Every distinct environment of the environment and experiment names (construction only:
    tracing all of them takes minutes; the pair entry is traced below)."""
    seen = {}
    for name in (*envs.names(), *experiments.names()):
        seen.setdefault(named.config(name), name)
    assert len(seen) > 50
    for name in seen.values():
        env = interfaces.brax_env(name, task_in_obs=True)
        assert isinstance(env, brax.envs.Env) and env.backend == "mjx"
        assert env.observation_size == env.native.observation_size + env.native.task_size
        assert env.action_size == env.native.action_size
        assert env.episode_length == 1000
    plain = interfaces.brax_env("cheetah_4")
    assert plain.observation_size == plain.native.observation_size and plain.task_size == 4


def test_brax_state_of_the_pair_entry(pair):
    assert isinstance(pair, BraxEnv) and pair.observation_size == 18 and pair.action_size == 6
    state = jax.eval_shape(pair.reset, jax.random.PRNGKey(0))  # traces, compiles nothing
    chex.assert_shape([state.obs, state.info["task"]], [(18,), (1,)])
    chex.assert_shape([state.reward, state.done, state.metrics["x_velocity"]], ())
    out = jax.eval_shape(pair.step, state, jax.ShapeDtypeStruct((6,), jnp.float32))
    chex.assert_trees_all_equal_shapes_and_dtypes(out.obs, state.obs)
    assert set(out.metrics) == {"nan", "x_velocity"} and set(out.info) == {"task"}


def test_training_wrap_under_jit_is_the_native_batched_env(pair):
    """Brax's ``wrap`` (vmap, episode, auto-reset) jitted: reset and every step equal
    ``hip_jax.envs.wrap`` (auto-reset, action repeat 1) from the same keys: observation (task
    appended), reward, done (termination or time limit), task in force; the episode after the
    auto-reset is a new one, not Brax's replay of the first."""
    wrapped = training.wrap(pair, episode_length=T, action_repeat=1)
    native = envs.wrap(pair.native, N)
    reset, step = jax.jit(wrapped.reset), jax.jit(wrapped.step)
    native_reset, native_step = jax.jit(native.reset), jax.jit(native.step)
    key = jax.random.PRNGKey(3)
    state, ref = reset(jax.random.split(key, N)), native_reset(key)
    first = np.asarray(state.obs)
    actions = jax.random.uniform(jax.random.PRNGKey(9), (STEPS, N, 6), minval=-1, maxval=1)
    tasks = []
    for t in range(STEPS + 1):
        if t:
            state, ref = step(state, actions[t - 1]), native_step(ref, actions[t - 1])
        finished = np.maximum(ref.done, ref.truncated)
        expected = {"obs": jnp.concatenate([ref.obs, ref.info["task"]], -1),
                    "reward": ref.reward, "done": finished,
                    "task": ref.info["task"],  # in force for the next step
                    # info describes the transition: the finished episode's task at its end
                    "info_task": jnp.where(finished[:, None] > 0, ref.info["step_task"],
                                           ref.info["task"])}
        got = {"obs": state.obs, "reward": state.reward, "done": state.done,
               "task": state.pipeline_state.info["task"], "info_task": state.info["task"]}
        chex.assert_trees_all_close(got, expected, rtol=1e-6, atol=1e-6)
        assert np.all(finished == (t == T))
        tasks.append(np.asarray(ref.info["task"])[:, 0])
    assert not np.allclose(np.asarray(state.obs), first)  # a fresh episode after the reset
    tasks = np.array(tasks)
    assert set(np.unique(tasks)) <= {0.0, 2.0}
    assert np.any(tasks[3] != tasks[2])  # the intra change at step 3 (native: same draws)
