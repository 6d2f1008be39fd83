"""Locomotion robots: equivalence with Gymnasium v5 (float64) and no NaN at the range limits.

Compiled programs: one float64 ``step`` per robot (plus HalfCheetah with every family at its
nominal values), and one float32 reset+1000-step rollout for Hopper and Walker2d (HalfCheetah's
limit test shares the wrapper program of ``test_envs_wrappers.py``).
"""

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import limit_params
from mujoco import mjx

from hip_jax import envs
from hip_jax.envs.base import State

GYM_IDS = {"halfcheetah": "HalfCheetah-v5", "hopper": "Hopper-v5", "walker2d": "Walker2d-v5"}
SIZES = {"halfcheetah": (17, 6, 0.05), "hopper": (11, 3, 0.008), "walker2d": (17, 6, 0.008)}
enable_x64 = jax.enable_x64 if hasattr(jax, "enable_x64") else jax.experimental.enable_x64


def _state_from_gym(env, data0, u, params):
    """A State whose physics is the Gymnasium env's current state (qpos, qvel, warm start)."""
    z = jnp.zeros(())
    # copies: jnp.asarray may alias NumPy memory that MuJoCo overwrites while JAX still reads it
    data = data0.replace(qpos=jnp.array(u.data.qpos.copy()), qvel=jnp.array(u.data.qvel.copy()),
                         qacc_warmstart=jnp.array(u.data.qacc_warmstart.copy()))
    info = {"task": jnp.zeros((env.task_size,)), "nan": z, "x_velocity": z}
    return State(data=data, obs=jnp.zeros((env.observation_size,)), reward=z, done=z,
                 truncated=z, step=jnp.zeros((), jnp.int32), params=params,
                 key=jax.random.PRNGKey(0), info=info)


@pytest.mark.parametrize("name", ["halfcheetah", "hopper", "walker2d"])
def test_matches_gymnasium_v5(name):
    """From identical states and actions, obs, reward and termination agree over 200 steps.

    HalfCheetah also runs with every family at its nominal values (target velocity 0, so the
    forward term is ``-|v_x|``): the model rewrites (friction, mass-derived fields) must be neutral.
    """
    with enable_x64(True):
        env = envs.make(name)
        obs_size, act_size, dt = SIZES[name]
        assert (env.observation_size, env.action_size, env.task_size) == (obs_size, act_size, 0)
        assert env.dt == pytest.approx(dt) and env.episode_length == 1000
        variants = [(env, {})]
        if name == "halfcheetah":
            full = envs.make(name, envs.FAMILIES, schedule="inter")
            variants.append((full, full.nominal_params()))
        runs = [(e, jax.jit(e.step), mjx.make_data(e.mjx_model), p) for e, p in variants]
        genv = gymnasium.make(GYM_IDS[name])
        genv.reset(seed=0)
        u = genv.unwrapped
        rng = np.random.default_rng(0)
        worst, terminations = np.zeros((len(runs), 3)), 0
        for _ in range(200):
            action = rng.uniform(-1.0, 1.0, act_size)
            outs = jax.block_until_ready([step(_state_from_gym(e, d0, u, p), jnp.array(action))
                                          for e, step, d0, p in runs])
            obs, reward, term, trunc, info = genv.step(action)
            expected = [reward, -abs(info["x_velocity"]) + info["reward_ctrl"]]
            for i, out in enumerate(outs):
                assert out.obs.dtype == jnp.float64
                assert float(out.done) == float(term)
                assert float(out.info["nan"]) == 0.0
                worst[i] = np.maximum(worst[i], [
                    np.abs(np.asarray(out.obs) - obs).max(),
                    abs(float(out.reward) - expected[i]),
                    abs(float(out.info["x_velocity"]) - info["x_velocity"]),
                ])
            if term or trunc:
                terminations += 1
                genv.reset()
        assert np.all(worst < 1e-4), worst
        if name != "halfcheetah":
            assert terminations > 0  # termination was exercised


@pytest.mark.parametrize("name", ["hopper", "walker2d"])
def test_no_nan_at_range_limits(name):
    """1000 random steps of 8 vmapped environments, each family at its range limits.

    Termination is ignored (the raw environment keeps stepping the fallen robot), so the physics
    runs all 1000 steps under the extreme values. Also checks Gymnasium's reset noise.
    """
    env = envs.make(name, envs.FAMILIES, schedule="inter")
    num = 8
    params = limit_params(env)

    @jax.jit
    def run(key, params):
        k_reset, k_act = jax.random.split(key)
        state0 = jax.vmap(env.reset)(jax.random.split(k_reset, num))
        state = state0.replace(params=params)

        def body(st, k):
            a = jax.random.uniform(k, (num, env.action_size), minval=-1.0, maxval=1.0)
            st = jax.vmap(env.step)(st, a)
            bad = ~(jnp.all(jnp.isfinite(st.obs)) & jnp.all(jnp.isfinite(st.reward))
                    & jnp.all(jnp.isfinite(st.data.qpos)) & jnp.all(jnp.isfinite(st.data.qvel)))
            return st, (bad, st.info["nan"].max(), jnp.abs(st.obs).max(), st.done.mean())

        st, stats = jax.lax.scan(body, state, jax.random.split(k_act, 1000))
        return state0, st, stats

    state0, final, (bad, nan, obs_max, done) = run(jax.random.PRNGKey(0), params)
    assert not np.any(np.asarray(bad)) and float(np.max(nan)) == 0.0
    assert np.asarray(final.step).tolist() == [1000] * num
    assert np.all(np.asarray(final.truncated) == 1.0)
    for f in params:  # inter: the values stay in force for the whole episode
        np.testing.assert_array_equal(np.asarray(final.params[f]), np.asarray(params[f]))
    np.testing.assert_allclose(np.asarray(final.info["task"][1]),
                               np.asarray(env.perturbations.task(
                                   jax.tree.map(lambda x: x[1], params))))
    assert float(np.mean(done)) > 0.0  # the extreme values do knock the robot over
    # reset: Gymnasium's uniform noise of 5e-3 on qpos and qvel; obs = qpos[1:], clip(qvel)
    qpos0 = np.asarray(env.mj_model.qpos0)
    dq = np.asarray(state0.data.qpos) - qpos0
    assert np.all(np.abs(dq) <= 5e-3) and np.all(np.abs(np.asarray(state0.data.qvel)) <= 5e-3)
    assert np.abs(dq).max() > 2.5e-3
    np.testing.assert_allclose(
        np.asarray(state0.obs),
        np.concatenate([np.asarray(state0.data.qpos)[:, 1:], np.asarray(state0.data.qvel)], 1))
