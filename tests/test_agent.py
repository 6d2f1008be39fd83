"""The agent: config, task sources, the update (jit + vmap over seeds), acting, clipping."""

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import OBS, TINY, A, K, random_batch, tiny

from hip_jax.config import AgentConfig
from hip_jax.model import losses, policy, update
from hip_jax.model.agent import Agent
from hip_jax.training import replay

leaves = jax.tree_util.tree_leaves


# ---------------------------------------------------------------------------------------------
# Config.


def test_config_rejects_bad_presets_and_agent_sizes():
    with pytest.raises(ValueError, match="'huge'.*allowed"):
        AgentConfig.preset("huge")
    with pytest.raises(ValueError, match="deter"):
        AgentConfig.preset("tiny", deter=3)
    with pytest.raises(ValueError, match="task_size=0.*oracle"):
        Agent(tiny(task_source="oracle"), OBS, A, 0)
    with pytest.raises(ValueError, match="obs_size=0"):
        Agent(TINY, 0, A, K)
    agent = Agent(TINY, OBS + 1, A, K)
    with pytest.raises(ValueError, match="batch.obs.*6"):
        losses.world_model_loss(agent, None, random_batch(jax.random.PRNGKey(0), 1, 2, 2), None)


# ---------------------------------------------------------------------------------------------
# Task sources.


@pytest.mark.parametrize("source,width", [("none", 0), ("inferred", TINY.latent_task_size),
                                          ("oracle", K)])
def test_task_input_shapes(source, width):
    agent = Agent(tiny(task_source=source), OBS, A, K)
    st = jax.eval_shape(agent.init, jax.random.PRNGKey(0))
    s, d = TINY.stoch_size, TINY.deter_size
    wm = st.wm_params["params"]
    assert wm["img_in"]["kernel"].shape[0] == s + A + width
    assert wm["obs_out"]["kernel"].shape[0] == d + TINY.encoder_units + width
    assert wm["decoder"]["Dense_0"]["kernel"].shape[0] == s + d + width
    assert wm["reward_head"]["MLP_0"]["Dense_0"]["kernel"].shape[0] == s + d + width
    assert st.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"].shape[0] == s + d + width
    assert st.critic_params["params"]["MLP_0"]["Dense_0"]["kernel"].shape[0] == s + d + width
    assert ("task_inference" in wm) == (source == "inferred")
    if source == "inferred":
        enc = wm["task_inference"]["set_encoder"]
        assert enc["shared"]["kernel"].shape == (2 * OBS + A + 1, TINY.set_encoder_units)
        assert enc["mean_out"]["kernel"].shape == (TINY.set_encoder_units, width)


@pytest.mark.parametrize("source", ["none", "oracle", "inferred"])
def test_which_inputs_the_world_model_consumes(source):
    agent = Agent(tiny(task_source=source), OBS, A, K)
    state = agent.init(jax.random.PRNGKey(0))
    batch = random_batch(jax.random.PRNGKey(1), b=2, length=4)
    key = jax.random.PRNGKey(2)
    jitted = jax.jit(lambda bt: losses.world_model_loss(agent, state.wm_params, bt, key)[0])
    loss = lambda bt: float(jitted(bt))
    base = loss(batch)
    other_task = batch.replace(task=batch.task + 1.0)
    other_ctx = batch.replace(ctx_reward=batch.ctx_reward + 1.0)
    assert (loss(other_task) != base) == (source == "oracle")
    assert (loss(other_ctx) != base) == (source == "inferred")
    task, _ = agent.sequence_task(state.wm_params, batch, key)
    if source == "inferred":  # one sample per sequence, the same at every step
        np.testing.assert_array_equal(task, jnp.broadcast_to(task[:, :1], task.shape))
        mean, _ = agent.infer_task(state.wm_params, batch.context)
        assert not np.allclose(task[:, 0], mean)
    else:
        assert (task is None) == (source == "none")


# ---------------------------------------------------------------------------------------------
# The update.


@pytest.fixture(scope="module")
def vmapped_update():
    agent = Agent(TINY, OBS, A, K)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    states = jax.vmap(agent.init)(keys)
    batches = jax.vmap(random_batch)(keys)
    step = functools.partial(update.update_step, agent)
    new, metrics = jax.jit(jax.vmap(step))(states, batches, keys)
    return agent, states, new, metrics


def test_update_is_vmappable_over_seeds(vmapped_update):
    _, states, new, metrics = vmapped_update
    for name in ("model_loss", "obs_loss", "reward_loss", "kl", "actor_loss", "value_loss",
                 "model_grad_norm", "actor_grad_norm", "value_grad_norm", "task_std"):
        assert metrics[name].shape == (2,) and metrics[name].dtype == jnp.float32, name
        assert np.all(np.isfinite(metrics[name])), name
    assert not np.allclose(metrics["model_loss"][0], metrics["model_loss"][1])
    np.testing.assert_array_equal(new.step, [1, 1])
    diff = lambda a, b: max(float(jnp.abs(x - y).max()) for x, y in
                            zip(leaves(a), leaves(b), strict=True))
    for name in ("wm_params", "actor_params", "critic_params", "target_params"):
        assert diff(getattr(states, name), getattr(new, name)) > 0, name
    # Soft target update: target = tau * new critic + (1 - tau) * old target.
    tau = TINY.target_tau
    expect = jax.tree_util.tree_map(lambda t, c: tau * c + (1 - tau) * t, states.target_params,
                                    new.critic_params)
    assert diff(expect, new.target_params) < 1e-6
    se = new.wm_params["params"]["task_inference"]["set_encoder"]
    old = states.wm_params["params"]["task_inference"]["set_encoder"]
    assert diff(se, old) > 0  # the set encoder is trained through the world-model loss


def test_model_step_leaves_actor_and_critic_unchanged():
    agent = Agent(tiny(task_source="inferred"), OBS, A, K)
    state = agent.init(jax.random.PRNGKey(0))
    batch = random_batch(jax.random.PRNGKey(1), b=2, length=4)
    step = jax.jit(functools.partial(update.model_step, agent))
    new, (post, task), _ = step(state, batch, jax.random.PRNGKey(2))
    same = lambda a, b: all(np.array_equal(x, y) for x, y in
                            zip(leaves(a), leaves(b), strict=True))
    for name in ("actor_params", "critic_params", "target_params", "actor_opt", "critic_opt"):
        assert same(getattr(state, name), getattr(new, name)), name
    assert not same(state.wm_params, new.wm_params)
    assert post.deter.shape == (2, 4, TINY.deter_size) and task.shape == (2, 4, 8)


# ---------------------------------------------------------------------------------------------
# Acting.


def test_fifo_and_reset():
    agent = Agent(tiny(context_size=3), OBS, A, K)
    ps = policy.init_policy_state(agent, 2)
    assert ps.context.obs.shape == (2, 3, OBS) and float(ps.context.mask.sum()) == 0
    for t in range(1, 5):
        ps = policy.observe_transition(ps, jnp.full((2, OBS), t - 1.0), jnp.full((2, A), t * 1.0),
                                      jnp.full((2,), 10.0 * t), jnp.full((2, OBS), t * 1.0))
        if t == 1:
            np.testing.assert_array_equal(ps.context.mask, [[0, 0, 1], [0, 0, 1]])
    np.testing.assert_array_equal(ps.context.next_obs[0, :, 0], [2, 3, 4])  # oldest first
    np.testing.assert_array_equal(ps.context.obs[0, :, 0], [1, 2, 3])
    np.testing.assert_array_equal(ps.context.reward[1], [20, 30, 40])
    ps = ps.replace(prev_action=jnp.ones((2, A)))
    ps = policy.reset_policy_state(agent, ps, jnp.array([True, False]))
    np.testing.assert_array_equal(ps.context.mask, [[0, 0, 0], [1, 1, 1]])
    assert float(jnp.abs(ps.context.obs[0]).sum()) == 0  # zeros for context_padding="zeros"
    np.testing.assert_array_equal(ps.prev_action, [[0, 0], [1, 1]])


@pytest.mark.parametrize("source", ["inferred", "oracle", "none"])
def test_act(source):
    agent = Agent(tiny(task_source=source), OBS, A, K)
    state = agent.init(jax.random.PRNGKey(0))
    ps = policy.init_policy_state(agent, 3)
    obs = jax.random.normal(jax.random.PRNGKey(1), (3, OBS))
    for t in range(3):
        ps = policy.observe_transition(ps, obs * t, jnp.full((3, A), 0.5), jnp.ones(3), obs)
    task = jax.random.normal(jax.random.PRNGKey(2), (3, K))
    key = jax.random.PRNGKey(3)
    ps1, a_explore = policy.act(agent, state, ps, obs, task, key, "explore")
    ps2, a_eval = policy.act(agent, state, ps, obs, task, key, "eval")
    assert a_explore.shape == (3, A) and np.all(np.abs(a_explore) <= 1.0)
    np.testing.assert_array_equal(ps1.prev_action, a_explore)
    assert not np.allclose(ps1.rssm.mean, ps.rssm.mean)  # the filter moved with obs
    if source == "inferred":
        mean, _ = agent.infer_task(state.wm_params, ps.context)
        np.testing.assert_array_equal(ps2.task, mean)  # eval: the posterior mean of l
        assert not np.allclose(ps1.task, mean)  # explore: a sample
    _, a_other = policy.act(agent, state, ps, obs, task + 2.0, key, "eval")
    assert (not np.allclose(a_other, a_eval)) == (source == "oracle")
    with pytest.raises(ValueError, match="mode='greedy'"):
        policy.act(agent, state, ps, obs, task, key, "greedy")


def test_a_five_step_episode_feeds_no_padded_row_to_any_loss():
    """A replay holding one 5-step episode (6 rows) and windows of L = 16 rows: the 10 padded
    rows of every window start no imagined rollout that counts, enter neither the actor's nor
    the critic's loss, and are no reconstruction target: garbage in them changes no loss and no
    gradient, while the same garbage in a valid row does."""
    cfg = tiny(task_source="inferred")
    agent = Agent(cfg, OBS, A, K)
    state = agent.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    rows = 6
    ep = dict(obs=rng.normal(size=(1, rows, OBS)), action=np.tanh(rng.normal(size=(1, rows, A))),
              reward=rng.normal(size=(1, rows)), terminal=np.zeros((1, rows)),
              task=np.zeros((1, rows, K)))
    ep["action"][:, 0] = ep["reward"][:, 0] = 0.0
    ep = {k: jnp.asarray(v, jnp.float32) for k, v in ep.items()}
    buf = replay.from_episodes(**ep, length=jnp.asarray([rows]), seq_len=cfg.seq_len)
    batch = replay.sample(buf, jax.random.PRNGKey(1), cfg.batch_size, cfg.seq_len,
                          cfg.context_size)
    np.testing.assert_array_equal(batch.mask, np.broadcast_to(np.arange(cfg.seq_len) < rows,
                                                              batch.mask.shape))
    key = jax.random.PRNGKey(2)

    @jax.jit
    def all_losses(batch, noise_rows):
        wm_loss, (post, task, _) = losses.world_model_loss(agent, state.wm_params, batch, key)
        # garbage posteriors (imagination starts) at the chosen rows
        garbage = 3.0 * jax.random.normal(jax.random.PRNGKey(3), post.stoch.shape)
        sel = noise_rows[None, :, None]
        post = post.replace(stoch=jnp.where(sel, garbage, post.stoch),
                            deter=jnp.where(sel, 1.0 + post.deter, post.deter))
        post = jax.tree_util.tree_map(jax.lax.stop_gradient, post)
        new, metrics = update.behavior_step(agent, state, state.wm_params, post,
                                            jax.lax.stop_gradient(task), key, batch.mask)
        return (wm_loss, metrics["actor_loss"], metrics["value_loss"],
                new.actor_params, new.critic_params)

    pad = jnp.arange(cfg.seq_len) >= rows
    base = all_losses(batch, jnp.zeros(cfg.seq_len, bool))
    # garbage observations, rewards and states in the padded rows only
    junk = batch.replace(obs=jnp.where(pad[None, :, None], 7.0, batch.obs),
                         reward=jnp.where(pad[None], -9.0, batch.reward))
    same = all_losses(junk, pad)
    chex.assert_trees_all_equal(base, same)
    # the same garbage in the last valid row changes every loss
    last = jnp.arange(cfg.seq_len) == rows - 1
    junk_valid = batch.replace(obs=jnp.where(last[None, :, None], 7.0, batch.obs))
    other = all_losses(junk_valid, last)
    for i in range(3):
        assert float(other[i]) != float(base[i])
