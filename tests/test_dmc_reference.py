"""DMC on MJX against dm_control on CPU MuJoCo (float64): observations, rewards, one step.

Standard tasks are compared with dm_control's own ``get_observation``/``get_reward``; TD-MPC2's
tasks with an independent float64 NumPy evaluation of their formulas (written below from the
definitions in nicklashansen/tdmpc2 ``tdmpc2/envs/tasks/``) on dm_control's physics state. Both from
the same physics state: the MJX data get dm_control's ``qpos``/``qvel``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from dm_control import suite
from dmc_references import (
    N_ROLLOUT,
    N_SYNTH,
    STANDARD,
    dm_env,
    flat,
    reference_reward,
    rollout_states,
    set_state,
    synthetic_states,
)

from hip_jax.envs import dmc
from hip_jax.envs.dmc.tasks import PREFIX, TASKS


@pytest.mark.parametrize("domain", list(TASKS))
def test_observations_and_rewards_match_from_the_same_state(domain):
    """Every task's reward and the observation, at rollout and synthetic states, for every env.

    The all-tasks environment gives each reward; every named environment of the domain (single
    tasks and benchmarks) must give the same through its ``lax.switch`` over its own task list.
    """
    rng = np.random.default_rng(2)
    q_roll, v_roll, _, _ = rollout_states(domain, N_ROLLOUT)
    mj = suite.load(domain, STANDARD[domain][0]).physics.model
    q_syn, v_syn = synthetic_states(domain, mj, rng, N_SYNTH)
    qpos, qvel = np.concatenate([q_roll, q_syn]), np.concatenate([v_roll, v_syn])
    tasks = tuple(TASKS[domain])
    env = dmc.make_multitask(domain, tasks)
    named = [dmc.make(n) for n in dmc.names() if n.startswith(PREFIX[domain] + "_")]
    assert {t for e in named for t in e.tasks} == set(tasks)

    @jax.jit
    @jax.vmap
    def evaluate(q, v):
        data = env.data_at(q, v)
        by_env = [
            jax.vmap(lambda k, e=e: e.reward(data, k))(jnp.arange(len(e.tasks))) for e in named
        ]
        return env.observation(data), env.task_rewards(data), env.features(data), by_env

    obs, rew, feats, by_env = jax.device_get(evaluate(jnp.asarray(qpos), jnp.asarray(qvel)))
    denv = dm_env(domain)
    ref_obs, ref_rew, ref_feat = [], [], []
    for q, v in zip(qpos, qvel, strict=True):
        set_state(denv.physics, q, v)
        ref_obs.append(flat(denv.task.get_observation(denv.physics)))
        ref_rew.append([reference_reward(denv.physics, domain, t, denv.task) for t in tasks])
        nd = denv.physics.named.data
        if domain == "cheetah":
            ref_feat.append(
                (nd.sensordata["torso_subtreelinvel"][0], nd.subtree_angmom["torso"][1])
            )
    ref_obs, ref_rew = np.array(ref_obs), np.array(ref_rew)
    assert obs.shape == ref_obs.shape == (len(qpos), env.observation_size)
    np.testing.assert_allclose(obs, ref_obs, atol=1e-4, rtol=1e-5)
    for i, task in enumerate(tasks):
        np.testing.assert_allclose(rew[:, i], ref_rew[:, i], atol=1e-4, err_msg=task)
        # the states exercise each reward: it takes clearly different values across them
        assert ref_rew[:, i].max() - ref_rew[:, i].min() > 0.3, (task, ref_rew[:, i].max())
    for e, r in zip(named, by_env, strict=True):
        for k, task in enumerate(e.tasks):
            np.testing.assert_allclose(
                r[:, k], rew[:, tasks.index(task)], atol=1e-6, err_msg=repr(e)
            )
    if domain == "cheetah":  # speed (subtreelinvel sensor) and subtree angular momentum (flip)
        ref = np.array(ref_feat)
        np.testing.assert_allclose(feats["speed"], ref[:, 0], atol=1e-4, rtol=1e-5)
        np.testing.assert_allclose(feats["angmom"], ref[:, 1], atol=1e-4, rtol=1e-4)
        assert np.abs(ref[:, 1]).max() > 8.0  # flip's spin threshold is reached
