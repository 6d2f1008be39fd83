"""Perturbation families, oracle vector and schedules (the registry and its bad-input checks:
test_envs_registry.py).

The physics tests share one compiled program: HalfCheetah with every family, ``intra`` schedule
(period 25), batched by the wrapper over 8 environments that start from one physical state with
a different family active in each (``batch`` fixture).
"""


import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from hip_jax import envs
from hip_jax.envs import locomotion
from hip_jax.envs.perturbations import FAMILIES, Perturbations, parse_config

enable_x64 = jax.enable_x64 if hasattr(jax, "enable_x64") else jax.experimental.enable_x64
PERIOD = 25


# ------------------------------------------------------------------ sampling, oracle, schedule
def _perturbations(name, families=FAMILIES, schedule="intra", **kw):
    m = mujoco.MjModel.from_xml_path(locomotion.asset_path(locomotion.ROBOTS[name].xml))
    config = parse_config(families, schedule, PERIOD, **kw)
    return m, Perturbations(config, m, feet=locomotion.ROBOTS[name].feet)


def test_sampling_ranges_and_subsets():
    m, pert = _perturbations("hopper", wind=(-3.0, 5.0))
    p = jax.jit(jax.vmap(pert.sample))(jax.random.split(jax.random.PRNGKey(0), 4000))
    p = jax.tree.map(np.asarray, p)
    for f, (low, high) in pert.config.ranges:
        v = p[f] if f != "mass" else p[f][p[f] != 1.0]
        assert v.min() >= low and v.max() <= high, f
        assert v.min() < low + 0.05 * (high - low) and v.max() > high - 0.05 * (high - low), f
    assert p["wind"].shape == (4000, 4, 3) and p["friction"].shape == (4000, 1)
    np.testing.assert_array_equal(p["actuator"].sum(-1), 1.0)
    np.testing.assert_allclose(p["actuator"].mean(0), 1 / 3, atol=0.03)  # uniform actuator
    counts = (p["mass"] != 1.0).sum(-1)  # a random number of bodies, 1..4, about uniform
    np.testing.assert_allclose(np.bincount(counts, minlength=5)[1:] / 4000, 0.25, atol=0.03)
    np.testing.assert_allclose((p["mass"] != 1.0).mean(0), 0.625, atol=0.03)  # any body
    _, every = _perturbations("hopper", ("mass",), mass_subset="all")
    assert np.all(np.asarray(every.sample(jax.random.PRNGKey(1))["mass"]) != 1.0)


def test_oracle_layout_and_intra_resample():
    _, pert = _perturbations("halfcheetah")
    params = pert.sample(jax.random.PRNGKey(3))
    task = np.asarray(pert.task(params))
    assert task.shape == (pert.task_size,)
    for f, sl in pert.task_slices.items():
        np.testing.assert_array_equal(task[sl], np.ravel(params[f]))
    key = jax.random.PRNGKey(4)
    resample = jax.jit(pert.resample)
    for step in range(1, 3 * PERIOD + 1):
        new, key = resample(params, key, jnp.int32(step))
        changed = not np.array_equal(np.asarray(pert.task(new)), np.asarray(pert.task(params)))
        assert changed == (step % PERIOD == 0), step
        params = new
    _, inter = _perturbations("halfcheetah", schedule="inter")
    assert inter.resample(params, key, jnp.int32(PERIOD)) == (params, key)


@pytest.mark.parametrize("name", ["halfcheetah", "hopper", "walker2d"])
def test_mass_derived_fields_match_mj_setconst(name):
    """Mass, inertia, subtree mass, invweight0, M0 and acc0 as MuJoCo's mj_setConst."""
    with enable_x64(True):
        m, pert = _perturbations(name, ("mass", "friction"), mass_subset="all")
        mx = pert.prepare(mjx.put_model(m, impl="jax"))
        params = pert.sample(jax.random.PRNGKey(5))
        got = pert.model(mx, params)
        ref = mujoco.MjModel.from_xml_path(locomotion.asset_path(locomotion.ROBOTS[name].xml))
        scale = np.concatenate([[1.0], np.asarray(params["mass"])])
        ref.body_mass[:] *= scale
        ref.body_inertia[:] *= scale[:, None]
        mujoco.mj_setConst(ref, mujoco.MjData(ref))
        for field in ("body_mass", "body_inertia", "body_subtreemass", "body_invweight0",
                      "dof_invweight0", "dof_M0", "actuator_acc0"):
            np.testing.assert_allclose(np.asarray(getattr(got, field)), getattr(ref, field),
                                       rtol=1e-9, atol=1e-12, err_msg=field)
        assert np.abs(ref.body_invweight0 - m.body_invweight0).max() > 1e-3  # it did change
        # friction: every floor contact keeps its friction; the feet get the drawn value
        fr, fr0 = np.asarray(got.geom_friction), m.geom_friction
        floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        feet = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g)
                for g in locomotion.ROBOTS[name].feet]
        others = [g for g in range(m.ngeom) if g not in feet and g != floor]
        np.testing.assert_array_equal(np.maximum(fr[others], fr[floor]),
                                      np.maximum(fr0[others], fr0[floor]))
        np.testing.assert_allclose(np.maximum(fr[feet], fr[floor])[:, 0], params["friction"])


# --------------------------------------------------------------- families in the physics (MJX)
@pytest.fixture(scope="module")
def batch():
    """8 environments from one physical state; env i has only family ``ACTIVE[i]`` active."""
    env = envs.make("halfcheetah", FAMILIES, schedule="intra", period=PERIOD)
    benv = envs.wrap(env, 8)
    step = jax.jit(benv.step)
    state = jax.jit(benv.reset)(jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    params = {f: np.repeat(np.asarray(v)[None], 8, 0) for f, v in env.nominal_params().items()}
    params["wind"][1] = rng.uniform(-10, 10, (7, 3))
    params["joint"][2] = rng.uniform(-20, 20, 6)
    params["actuator"][3, 2] = params["actuator"][4, 2] = 1.0
    params["mass"][5] = [0.3, 2.5, 1.0, 0.5, 1.0, 2.0, 0.1]
    params["friction"][6] = [0.1, 0.1]
    params["target_velocity"][7] = 3.0
    params = {f: jnp.asarray(v, jnp.float32) for f, v in params.items()}
    same = jax.tree.map(lambda x: jnp.broadcast_to(x[:1], x.shape), (state.data, state.obs))
    start = state.replace(data=same[0], obs=same[1], params=params)
    traj, st = [], start
    for _ in range(PERIOD - 1):
        action = np.repeat(rng.uniform(-1, 1, (1, 6)), 8, 0)
        action[4, 2] = -action[3, 2]  # env 4: only the deactivated coordinate differs
        st = step(st, jnp.asarray(action, jnp.float32))
        traj.append((action, jax.tree.map(np.asarray, st)))
    return env, benv, step, start, params, traj, state


def _diff(traj, i, j=0):
    return max(np.abs(s.obs[i] - s.obs[j]).max() for _, s in traj)


def test_reset_noise_and_batch(batch):
    env, benv, _, _, _, _, state = batch
    dq = np.asarray(state.data.qpos) - np.asarray(env.mj_model.qpos0)
    assert np.all(np.abs(dq) <= 0.1) and np.abs(dq).max() > 0.05  # HalfCheetah: U(-0.1, 0.1)
    qvel = np.asarray(state.data.qvel)
    assert 0.05 < qvel.std() < 0.2 and np.abs(qvel).max() > 0.1  # 0.1 * N(0, 1)
    np.testing.assert_array_equal(np.asarray(state.obs),
                                  np.concatenate([np.asarray(state.data.qpos)[:, 1:], qvel], 1))
    assert state.obs.shape == (8, 17) and state.info["task"].shape == (8, env.task_size)
    np.testing.assert_array_equal(np.asarray(state.info["first"]), 1.0)
    task = np.asarray(state.info["task"])
    assert len({tuple(t) for t in task}) == 8  # each environment draws its own values


def test_wind_and_joint_forces(batch):
    env, _, _, _, params, traj, _ = batch
    dofs = env.mj_model.jnt_dofadr[env.mj_model.actuator_trnid[:, 0]]
    for _, s in traj:
        np.testing.assert_allclose(s.data.xfrc_applied[1, 1:, :3], params["wind"][1])
        assert np.all(s.data.xfrc_applied[1, 0] == 0) and np.all(s.data.xfrc_applied[1, :, 3:] == 0)
        np.testing.assert_allclose(s.data.qfrc_applied[2, dofs], params["joint"][2])
        assert np.all(s.data.xfrc_applied[[0, 2]] == 0) and np.all(s.data.qfrc_applied[[0, 1]] == 0)
    assert _diff(traj, 1) > 1e-2 and _diff(traj, 2) > 1e-2  # the trajectory moves


def test_actuator_mask(batch):
    _, _, _, _, _, traj, _ = batch
    assert _diff(traj, 4, 3) == 0.0  # the deactivated coordinate has no effect at all
    assert _diff(traj, 3) > 1e-2  # (while it has one on the nominal robot)
    for _, s in traj:
        assert s.data.ctrl[3, 2] == 0.0 and s.data.ctrl[0, 2] != 0.0


def test_mass_and_friction_change_model_and_dynamics(batch):
    env, _, _, _, params, traj, _ = batch
    p5 = jax.tree.map(lambda x: x[5], params)
    model = env.model(p5)
    scale = np.concatenate([[1.0], np.asarray(p5["mass"])])
    np.testing.assert_allclose(np.asarray(model.body_mass), env.mj_model.body_mass * scale,
                               rtol=1e-6)
    np.testing.assert_allclose(np.asarray(model.body_inertia),
                               env.mj_model.body_inertia * scale[:, None], rtol=1e-6)
    assert _diff(traj, 5) > 1e-2
    model6 = env.model(jax.tree.map(lambda x: x[6], params))
    feet = [mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_GEOM, g)
            for g in ("bfoot", "ffoot")]
    np.testing.assert_allclose(np.asarray(model6.geom_friction)[feet, 0], 0.1)
    assert _diff(traj, 6) > 1e-2  # the feet slip once the cheetah has landed


def test_target_velocity_reward_and_oracle(batch):
    env, _, _, _, params, traj, _ = batch
    for t, (action, s) in enumerate(traj):
        ctrl = 0.1 * np.sum(action[0] ** 2)
        np.testing.assert_array_equal(s.obs[7], s.obs[0])  # the objective only
        v = s.info["x_velocity"]
        np.testing.assert_allclose(s.reward[7], -abs(v[7] - 3.0) - ctrl, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(s.reward[0], -abs(v[0]) - ctrl, rtol=1e-5, atol=1e-5)
        task = env.perturbations.task(jax.tree.map(lambda x: x[7], params))
        np.testing.assert_array_equal(s.info["task"][7], np.asarray(task))
        for f, sl in env.perturbations.task_slices.items():
            np.testing.assert_array_equal(s.info["task"][:, sl], s.params[f].reshape(8, -1))
            np.testing.assert_array_equal(s.params[f], np.asarray(params[f]))
        assert np.all(s.step == t + 1)


def test_intra_schedule_and_auto_reset_of_one_env(batch):
    """Values change exactly at steps 25 and 50; a NaN ends one episode, reset alone."""
    env, benv, step, _, _, traj, _ = batch
    st, prev = traj[-1][1], traj[-1][1].info["task"]
    rng = np.random.default_rng(1)
    for t in range(PERIOD, 2 * PERIOD + 6):
        st = step(st, jnp.asarray(rng.uniform(-1, 1, (8, 6)), jnp.float32))
        task = np.asarray(st.info["task"])
        changed = np.any(task != prev, axis=1)
        assert np.all(changed == (t % PERIOD == 0)), t
        prev = task
    assert np.all(np.asarray(st.info["first"]) == 0.0)
    broken = st.replace(data=st.data.replace(qvel=st.data.qvel.at[3].set(jnp.nan)))
    out = jax.tree.map(np.asarray, step(broken, jnp.zeros((8, 6))))
    np.testing.assert_array_equal(out.info["nan"], np.eye(8)[3])
    np.testing.assert_array_equal(out.done, np.eye(8)[3])
    np.testing.assert_array_equal(out.info["first"], np.eye(8)[3])
    assert np.all(np.isfinite(out.reward)) and out.reward[3] == 0.0
    np.testing.assert_array_equal(out.info["last_obs"][3], 0.0)
    assert np.all(np.isfinite(out.obs)) and np.abs(out.obs[3]).max() > 0
    assert out.step[3] == 0 and np.all(np.delete(out.step, 3) == 2 * PERIOD + 6)
    assert np.any(out.info["task"][3] != prev[3])  # new values for env 3 alone
    np.testing.assert_array_equal(np.delete(out.info["task"], 3, 0), np.delete(prev, 3, 0))
    np.testing.assert_array_equal(np.delete(out.obs, 3, 0), np.delete(out.info["last_obs"], 3, 0))
    after = step(step(jax.tree.map(jnp.asarray, out), jnp.zeros((8, 6))), jnp.zeros((8, 6)))
    assert np.all(np.asarray(after.info["nan"]) == 0) and np.all(np.isfinite(after.obs))
