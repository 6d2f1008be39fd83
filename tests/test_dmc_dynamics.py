"""DMC benchmarks on MJX, jitted and vmapped over 8 environments: resets, one step, 1000 steps.

One module-scoped fixture per domain compiles ``vmap(reset)`` and ``vmap(step)`` of the domain's
largest benchmark once (batch 8); every test of the domain reuses them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from dm_control import suite
from dmc_references import MODULES, STANDARD, flat, reference_reward, rollout_states, set_state
from scipy import stats

from hip_jax.envs import dmc
from hip_jax.envs.dmc.tasks import BENCHMARKS

BENCH = {"cheetah": "cheetah_10", "walker": "walker_8", "ball_in_cup": "cup_2",
         "pendulum": "pendulum_2"}  # fmt: skip
B = 8


@pytest.fixture(scope="module", params=list(BENCH))
def sim(request):
    env = dmc.make(BENCH[request.param])
    return request.param, env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


def _resets(reset, n_batches, seed=0):
    out = [reset(jax.random.split(jax.random.PRNGKey(seed + i), B)) for i in range(n_batches)]
    return jax.tree.map(lambda *x: np.concatenate(x), *jax.device_get(out))


def _dm_resets(domain, n, task=None):
    denv = suite.load(domain, task or STANDARD[domain][0], task_kwargs={"random": 3})
    return np.array([flat(denv.reset().observation) for _ in range(n)]), denv


def test_reset_matches_dm_control_in_distribution(sim):
    domain, env, reset, _ = sim
    s = _resets(reset, 12)
    n_tasks = len(env.tasks)
    # episode bookkeeping and the oracle task vector
    assert np.all(s.step == 0) and np.all(s.reward == 0) and np.all(s.done == 0)
    assert np.all(s.truncated == 0) and np.all(s.data.time == 0)
    np.testing.assert_array_equal(s.info["task"], np.eye(n_tasks)[s.params["task"]])
    assert np.all(np.isfinite(s.obs)) and s.obs.shape == (12 * B, env.observation_size)
    ref, denv = _dm_resets(domain, 200)
    if domain == "ball_in_cup":  # catch: collision-free anywhere; spin: in the cup 90% of the time
        m, d = denv.physics.model.ptr, mujoco.MjData(denv.physics.model.ptr)
        for q in s.data.qpos:
            d.qpos[:] = q
            mujoco.mj_forward(m, d)
            assert d.ncon == 0, q
        in_target = np.array([_in_target(denv, q) for q in s.data.qpos])
        spin = s.params["task"] == env.tasks.index("spin")
        assert 0.75 <= in_target[spin].mean() <= 1.0 and in_target[~spin].mean() < 0.3
        ours, coords = s.obs[~spin], [2, 3]  # ball x, z of the catch episodes
        assert np.all((ours[:, 2] > -0.2) & (ours[:, 2] < 0.2) & (ours[:, 3] > 0.2))
    else:
        ours = s.obs
        coords = {"cheetah": range(8), "walker": range(15), "pendulum": range(2)}[domain]
    for c in coords:
        if np.ptp(ref[:, c]) < 1e-9:  # not random (walker's torso height): the same constant
            np.testing.assert_allclose(ours[:, c], ref[0, c], atol=1e-5)
            continue
        p = stats.ks_2samp(ours[:, c], ref[:, c]).pvalue
        assert p > 1e-4, (c, p, ours[:, c].mean(), ref[:, c].mean())
    v = slice(len(ours[0]) - env.model.nv, None)
    if domain == "cheetah":  # settled: velocities as small as dm_control's after its 200 steps
        assert np.abs(ours[:, v]).max() < 10 * np.abs(ref[:, v]).max() + 1e-2
    else:
        assert np.all(ours[:, v] == 0) and np.all(ref[:, v] == 0)


def _in_target(denv, qpos):
    set_state(denv.physics, qpos, np.zeros_like(qpos))
    return denv.physics.in_target()


def _reference_physics(domain, tdmpc2_walker):
    """dm_control's physics. TD-MPC2's stored walker model (``tdmpc2/envs/tasks/walker.xml``)
    differs from dm_control's only in the floor's length (visual: planes are infinite), so its
    tasks step with dm_control's physics as it is; its motors keep ``ctrlrange="-1 1"``."""
    mod = MODULES[domain]
    xml, assets = mod.get_model_and_assets()
    if tdmpc2_walker:
        assert xml.count(b'ctrlrange="-1 1"') == 1  # the motors TD-MPC2's model keeps
    return mod.Physics.from_xml_string(xml, assets)


def test_one_step_matches_dm_control(sim):
    """One environment step from dm_control states, rows spread over every task of the benchmark."""
    domain, env, reset, step = sim
    qpos, qvel, warm, actions = rollout_states(domain, 2 * B, seed=5)
    tasks = BENCHMARKS[BENCH[domain]][1]
    denv = suite.load(domain, STANDARD[domain][0])
    physics = {False: denv.physics, True: _reference_physics(domain, domain == "walker")}
    for start in (0, B):
        rows = np.arange(start, start + B)
        s = reset(jax.random.split(jax.random.PRNGKey(start), B))
        task_ids = (rows % len(tasks)).astype(np.int32)
        dtype = s.data.qpos.dtype
        data = s.data.replace(
            qpos=jnp.asarray(qpos[rows], dtype),
            qvel=jnp.asarray(qvel[rows], dtype),
            qacc_warmstart=jnp.asarray(warm[rows], dtype),
        )
        s = s.replace(data=data, params={"task": jnp.asarray(task_ids)})
        out = jax.device_get(step(s, jnp.asarray(actions[rows], jnp.float32)))
        for j, r in enumerate(rows):
            task = tasks[task_ids[j]]
            tdmpc2 = domain == "walker" and task not in STANDARD[domain]
            p = physics[tdmpc2]
            set_state(p, qpos[r], qvel[r])
            p.data.qacc_warmstart[:] = warm[r]
            p.set_control(actions[r])  # the same torque for every task
            p.step(env.n_sub_steps)  # as control.Environment.step
            ref_obs = flat(denv.task.get_observation(p))
            np.testing.assert_allclose(out.obs[j], ref_obs, atol=2e-3, rtol=1e-3, err_msg=task)
            ref_r = reference_reward(p, domain, task, denv.task)
            assert abs(out.reward[j] - ref_r) < 2e-3, (task, out.reward[j], ref_r)
    assert np.all(out.step == 1) and np.all(out.done == 0) and np.all(out.truncated == 0)
    assert abs(env.dt - denv.control_timestep()) < 1e-12
    assert env.episode_length == round(denv._step_limit) == 1000


def test_1000_random_steps_stay_finite(sim):
    """8 environments, 1000 uniformly random actions: no NaN, rewards in [0, 1], truncation."""
    domain, env, reset, step = sim
    s = reset(jax.random.split(jax.random.PRNGKey(7), B))
    task0 = np.asarray(s.params["task"])
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (env.episode_length, B, env.action_size)).astype(np.float32)
    rewards, flags, obs_max = [], [], []
    for t in range(env.episode_length):
        s = step(s, actions[t])
        rewards.append(s.reward)
        flags.append(jnp.stack([s.done, s.truncated, s.info["nan"]]))
        obs_max.append(jnp.max(jnp.abs(s.obs)))
    rewards, flags = np.array(rewards), np.array(flags)
    assert np.isfinite(np.array(obs_max)).all() and np.isfinite(np.asarray(s.data.qpos)).all()
    assert np.all(flags[:, 0] == 0) and np.all(flags[:, 2] == 0)  # no termination, no NaN
    assert np.all(flags[:-1, 1] == 0) and np.all(flags[-1, 1] == 1)  # truncated at step 1000
    assert np.all((rewards >= 0) & (rewards <= 1)) and rewards.std() > 0
    np.testing.assert_array_equal(s.params["task"], task0)  # the task holds for the episode
    assert np.all(np.asarray(s.step) == env.episode_length)
