"""DMC environments: names and attributes, bad input, the tolerance, the task draw, the wrapper.

The physics and rewards against dm_control are in test_dmc_reference.py and test_dmc_dynamics.py.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from dm_control import suite
from dm_control.utils import rewards as dm_rewards
from scipy import stats

import hip_jax.envs as envs
from hip_jax.envs import dmc, wrappers
from hip_jax.envs.dmc.tasks import BENCHMARKS, PREFIX, REDUCED, TASKS, tolerance

# The paper's Table "Multi-task benchmarks" (Appendix C.2), transcribed from the .tex.
PAPER = {
    "cheetah_4": "stand_front stand_back run_front run_back",
    "cheetah_10": "run_backwards stand_front stand_back jump run_front run_back lie_down legs_up "
    "flip flip_backwards",
    "walker_4": "walk_backwards run_backwards walk run",
    "walker_8": "walk_backwards arabesque lie_down legs_up headstand walk flip backflip",
    "cup_2": "catch spin",
    "pendulum_2": "swingup spin",
}
DM_TASK = {"cheetah": "run", "walker": "walk", "ball_in_cup": "catch", "pendulum": "swingup"}


def test_names_cover_the_issue_and_the_paper():
    got = dmc.names()
    assert len(got) == len(set(got))
    for name in ("cheetah_run", "cheetah_stand_front", "walker_walk", "walker_headstand",
                 "cup_catch", "cup_spin", "pendulum_swingup", "pendulum_spin"):  # fmt: skip
        assert name in got
    assert {n: " ".join(t) for n, (_, t) in BENCHMARKS.items()} == PAPER
    assert set(PAPER) <= set(got)
    singles = {f"{PREFIX[d]}_{t}" for d in TASKS for t in TASKS[d]}
    assert set(got) == singles | set(PAPER) | set(REDUCED)
    assert not set(REDUCED) & set(PAPER)
    for domain, skills in REDUCED.values():  # skills of opposite direction, dense rewards
        assert len(skills) == 2 and all(s in TASKS[domain] for s in skills)
    assert len(TASKS["cheetah"]) == 11 and len(TASKS["walker"]) == 11  # walker adds dm's stand
    assert set(dmc.names()) <= set(envs.names())  # the registry dispatches to this module
    assert isinstance(envs.make("cup_catch"), dmc.DMCEnv)


@pytest.mark.parametrize("domain", list(TASKS))
def test_attributes_match_dm_control(domain):
    denv = suite.load(domain, DM_TASK[domain])
    obs_size = sum(int(np.prod(v.shape)) for v in denv.observation_spec().values())
    for name in [n for n in dmc.names() if n.startswith(PREFIX[domain] + "_")]:
        env = dmc.make(name)
        assert env.domain == domain
        assert env.observation_size == obs_size
        assert env.action_size == denv.action_spec().shape[0]
        assert env.task_size == (len(env.tasks) if name in {**BENCHMARKS, **REDUCED} else 0)
        assert env.episode_length == 1000 and abs(env.dt - denv.control_timestep()) < 1e-12
        assert env.n_sub_steps * env.mj_model.opt.timestep == pytest.approx(env.dt)
        # TD-MPC2's walker model keeps dm_control's motors (ctrlrange -1 1, same gears), so no
        # task of a multi-task benchmark acts with another torque (a hidden dynamics change)
        np.testing.assert_array_equal(
            env.mj_model.actuator_ctrlrange, [[-1.0, 1.0]] * env.action_size
        )
        np.testing.assert_array_equal(np.asarray(env._action_scale), 1.0)
        assert not env.mj_model.opt.enableflags & int(mujoco.mjtEnableBit.mjENBL_ENERGY)
    assert dmc.make(name, episode_length=50).episode_length == 50


def test_bad_input_raises_value_error():
    with pytest.raises(ValueError, match="unknown DMC environment 'cheetah_fly'.*allowed"):
        dmc.make("cheetah_fly")
    with pytest.raises(ValueError, match="unknown keyword.*perturbations.*allowed"):
        envs.make("cheetah_run", perturbations="wind", schedule="inter")
    with pytest.raises(ValueError, match="episode_length"):
        dmc.make("walker_walk", episode_length=0)
    with pytest.raises(ValueError, match="unknown DMC domain 'hopper'.*allowed"):
        dmc.make_multitask("hopper", ("hop",))
    with pytest.raises(ValueError, match="unknown walker task.*'fly'.*allowed"):
        dmc.make_multitask("walker", ("walk", "fly"))
    with pytest.raises(ValueError, match="repeated"):
        dmc.make_multitask("walker", ("walk", "walk"))
    env = dmc.make("pendulum_2")
    with pytest.raises(ValueError, match="task id 2 out of range.*0..1"):
        env.reset_to_task(jax.random.PRNGKey(0), 2)
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))  # abstract: nothing compiles
    with pytest.raises(ValueError, match=r"action shape \(2,\) does not match \(1,\)"):
        jax.eval_shape(env.step, state, jnp.zeros(2))


SIGMOIDS = ("gaussian", "hyperbolic", "long_tail", "reciprocal", "cosine", "linear", "quadratic",
            "tanh_squared")  # fmt: skip


def test_tolerance_equals_dm_control():
    x = np.linspace(-6.0, 6.0, 241)
    inf = float("inf")
    for sigmoid, bounds, margin, value in itertools.product(
        SIGMOIDS, [(0.0, 0.0), (-1.0, 2.0), (1.2, inf), (-inf, -0.5)], [0.0, 0.25, 3.0],
        [0.1, 0.5, 0.0],
    ):  # fmt: skip
        if value == 0.0 and sigmoid not in ("cosine", "linear", "quadratic") and margin > 0:
            continue  # dm_control rejects it (checked below)
        kw = dict(bounds=bounds, margin=margin, sigmoid=sigmoid, value_at_margin=value)
        want = dm_rewards.tolerance(x, **kw)
        np.testing.assert_allclose(np.asarray(tolerance(jnp.asarray(x), **kw)), want, atol=1e-6)
    for kw in (dict(bounds=(1.0, 0.0)), dict(margin=-1.0), dict(margin=1.0, sigmoid="nope"),
               dict(margin=1.0, value_at_margin=0.0), dict(margin=1.0, sigmoid="linear",
               value_at_margin=1.0)):  # fmt: skip
        with pytest.raises(ValueError):
            dm_rewards.tolerance(0.5, **kw)
        with pytest.raises(ValueError, match="tolerance"):
            tolerance(0.5, **kw)


def test_multitask_draw_is_uniform_and_feeds_reset():
    keys = jax.random.split(jax.random.PRNGKey(0), 20000)
    for name in ("cheetah_10", "walker_8"):
        env = dmc.make(name)
        ids = np.asarray(jax.jit(jax.vmap(env.sample_task))(keys))
        counts = np.bincount(ids, minlength=len(env.tasks))
        assert len(counts) == len(env.tasks)
        assert stats.chisquare(counts).pvalue > 1e-3, counts
    env = dmc.make("pendulum_2")  # reset uses sample_task(split(key)[0]); the oracle is one-hot
    keys = jax.random.split(jax.random.PRNGKey(1), 8)
    state = jax.jit(jax.vmap(env.reset))(keys)
    want = jax.vmap(lambda k: env.sample_task(jax.random.split(k)[0]))(keys)
    np.testing.assert_array_equal(state.params["task"], want)
    np.testing.assert_array_equal(state.info["task"], np.eye(2)[np.asarray(want)])
    assert 0 < np.asarray(want).sum() < 8  # both tasks among 8 draws
    single = dmc.make("pendulum_spin")
    assert single.task_size == 0
    assert jax.eval_shape(single.reset, keys[0]).info["task"].shape == (0,)


def test_runs_under_the_batched_wrapper():
    """Action repeat 2, auto-reset at the (shortened) time limit, a new task per episode."""
    env = dmc.make("pendulum_2", episode_length=6)
    benv = wrappers.wrap(env, num_envs=8, action_repeat=2)
    assert benv.episode_length == 3 and benv.task_size == 2
    step = jax.jit(benv.step)
    state = jax.jit(benv.reset)(jax.random.PRNGKey(0))
    tasks, firsts = [np.asarray(state.params["task"])], []
    for t in range(9):
        state = step(state, jnp.full((8, 1), 0.5))
        tasks.append(np.asarray(state.params["task"]))
        firsts.append(np.asarray(state.info["first"]))
        assert np.all(np.isfinite(state.obs)) and np.all((state.reward >= 0) & (state.reward <= 2))
        assert np.all(state.truncated == (t % 3 == 2))
        assert np.all(state.step == (0 if t % 3 == 2 else 2 * (t % 3 + 1)))
    assert np.all(np.array(firsts)[2::3] == 1) and np.all(np.array(firsts)[0::3] == 0)
    tasks = np.array(tasks)
    assert np.all(tasks[1:3] == tasks[0])  # fixed within an episode, redrawn at resets
    assert np.any(tasks[3] != tasks[0]) or np.any(tasks[6] != tasks[3])
    np.testing.assert_array_equal(state.info["task"], np.eye(2)[tasks[-1]])
