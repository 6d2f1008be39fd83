"""The agent: config, task sources, the update (jit + vmap over seeds), acting, clipping."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from hip_jax.config import AgentConfig
from hip_jax.model.agent import Agent
from hip_jax.model.networks import clip_by_global_norm, global_norm
from hip_jax.training import replay

leaves = jax.tree_util.tree_leaves

OBS, A, K = 5, 2, 3
TINY = AgentConfig.preset("tiny")


def tiny(**kw):
    return dataclasses.replace(TINY, **kw)


# ---------------------------------------------------------------------------------------------
# Config.


def test_config_defaults_follow_the_paper_and_dreamer_v1():
    c = AgentConfig.preset("paper")
    assert c == AgentConfig()
    assert (c.task_source, c.latent_task_size, c.set_encoder_units, c.context_size) == (
        "inferred", 20, 240, 20)
    assert (c.deter_size, c.stoch_size, c.hidden_size, c.min_std, c.units) == (200, 30, 200, 0.1,
                                                                              400)
    assert (c.reward_layers, c.value_layers, c.actor_layers) == (2, 3, 4)
    assert (c.model_lr, c.actor_lr, c.value_lr, c.grad_clip) == (6e-4, 8e-5, 8e-5, 100.0)
    assert (c.free_nats, c.kl_balance, c.discount, c.lambda_, c.horizon) == (3.0, 0.8, 0.99,
                                                                             0.95, 15)
    assert (c.batch_size, c.seq_len, c.target_update, c.target_tau, c.target_period) == (
        50, 50, "soft", 0.05, 100)
    assert (c.task_forgetting, c.context_padding, c.expl_noise) == (1.0, "mask", 0.3)
    assert (c.pcont, c.pcont_scale, c.pcont_layers) == (False, 10.0, 3)  # Dreamer v1's pcont
    assert hash(c) == hash(AgentConfig())
    t = AgentConfig.preset("tiny", task_source="none")
    assert t.task_source == "none" and t.deter_size < c.deter_size


@pytest.mark.parametrize("field,value,allowed", [
    ("task_source", "latent", "inferred"), ("context_padding", "pad", "mask"),
    ("target_update", "polyak", "soft"), ("task_forgetting", 0.0, "(0, 1]"),
    ("task_forgetting", 1.2, "(0, 1]"), ("kl_balance", 1.5, "[0, 1]"),
    ("horizon", 0, ">= 1"), ("context_size", 2.5, ">= 1"), ("model_lr", -1.0, "> 0"),
    ("free_nats", float("nan"), ">= 0"), ("pcont", "yes", "true or false"),
    ("pcont_scale", -1.0, ">= 0"), ("pcont_layers", -1, ">= 0"),
])
def test_config_rejects_bad_values(field, value, allowed):
    with pytest.raises(ValueError, match=field) as err:
        tiny(**{field: value})
    assert repr(value) in str(err.value) and allowed in str(err.value)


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
        agent.world_model_loss(None, random_batch(jax.random.PRNGKey(0), 1, 2, 2), None)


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


def random_batch(key, b=TINY.batch_size, length=TINY.seq_len, n=TINY.context_size):
    ks = jax.random.split(key, 8)
    nrm = jax.random.normal
    return replay.Batch(
        obs=nrm(ks[0], (b, length, OBS)), action=jnp.tanh(nrm(ks[1], (b, length, A))),
        reward=nrm(ks[2], (b, length)), terminal=jnp.zeros((b, length)),
        task=jnp.broadcast_to(nrm(ks[3], (b, 1, K)), (b, length, K)),
        mask=jnp.ones((b, length)), ctx_obs=nrm(ks[4], (b, n, OBS)),
        ctx_action=jnp.tanh(nrm(ks[5], (b, n, A))), ctx_reward=nrm(ks[6], (b, n)),
        ctx_next_obs=nrm(ks[7], (b, n, OBS)), ctx_mask=jnp.ones((b, n)).at[0, :3].set(0.0))


@pytest.mark.parametrize("source", ["none", "oracle", "inferred"])
def test_which_inputs_the_world_model_consumes(source):
    agent = Agent(tiny(task_source=source), OBS, A, K)
    state = agent.init(jax.random.PRNGKey(0))
    batch = random_batch(jax.random.PRNGKey(1), b=2, length=4)
    key = jax.random.PRNGKey(2)
    jitted = jax.jit(lambda bt: agent.world_model_loss(state.wm_params, bt, key)[0])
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
    new, metrics = jax.jit(jax.vmap(agent.update))(states, batches, keys)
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
    new, (post, task), _ = jax.jit(agent.model_step)(state, batch, jax.random.PRNGKey(2))
    same = lambda a, b: all(np.array_equal(x, y) for x, y in
                            zip(leaves(a), leaves(b), strict=True))
    for name in ("actor_params", "critic_params", "target_params", "actor_opt", "critic_opt"):
        assert same(getattr(state, name), getattr(new, name)), name
    assert not same(state.wm_params, new.wm_params)
    assert post.deter.shape == (2, 4, TINY.deter_size) and task.shape == (2, 4, 8)


def test_global_norm_clipping_equals_optax():
    ks = jax.random.split(jax.random.PRNGKey(0), 4)
    tree = {"a": jax.random.normal(ks[0], (7, 5)), "b": {"c": jax.random.normal(ks[1], (1,)),
            "d": jax.random.normal(ks[2], ())}, "e": jax.random.normal(ks[3], (3, 2, 4))}
    norm = float(optax.tree.norm(tree))
    np.testing.assert_allclose(global_norm(tree), norm, rtol=1e-6)

    @jax.jit
    def both(t, max_norm):
        ours = clip_by_global_norm(max_norm).update(t, optax.EmptyState())[0]
        ref = optax.clip_by_global_norm(max_norm).update(t, optax.EmptyState())[0]
        return ours, ref

    for max_norm in (norm / 3, norm * 2):
        ours, ref = both(tree, max_norm)
        for x, y in zip(leaves(ours), leaves(ref), strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)
    assert abs(float(global_norm(both(tree, norm / 3)[0])) - norm / 3) < 1e-4 * norm


# ---------------------------------------------------------------------------------------------
# Acting.


def test_fifo_and_reset():
    agent = Agent(tiny(context_size=3), OBS, A, K)
    ps = agent.init_policy_state(2)
    assert ps.context.obs.shape == (2, 3, OBS) and float(ps.context.mask.sum()) == 0
    for t in range(1, 5):
        ps = agent.observe_transition(ps, jnp.full((2, OBS), t - 1.0), jnp.full((2, A), t * 1.0),
                                      jnp.full((2,), 10.0 * t), jnp.full((2, OBS), t * 1.0))
        if t == 1:
            np.testing.assert_array_equal(ps.context.mask, [[0, 0, 1], [0, 0, 1]])
    np.testing.assert_array_equal(ps.context.next_obs[0, :, 0], [2, 3, 4])  # oldest first
    np.testing.assert_array_equal(ps.context.obs[0, :, 0], [1, 2, 3])
    np.testing.assert_array_equal(ps.context.reward[1], [20, 30, 40])
    ps = ps.replace(prev_action=jnp.ones((2, A)))
    ps = agent.reset_policy_state(ps, jnp.array([True, False]))
    np.testing.assert_array_equal(ps.context.mask, [[0, 0, 0], [1, 1, 1]])
    assert float(jnp.abs(ps.context.obs[0]).sum()) == 0  # zeros for context_padding="zeros"
    np.testing.assert_array_equal(ps.prev_action, [[0, 0], [1, 1]])


@pytest.mark.parametrize("source", ["inferred", "oracle", "none"])
def test_act(source):
    agent = Agent(tiny(task_source=source), OBS, A, K)
    state = agent.init(jax.random.PRNGKey(0))
    ps = agent.init_policy_state(3)
    obs = jax.random.normal(jax.random.PRNGKey(1), (3, OBS))
    for t in range(3):
        ps = agent.observe_transition(ps, obs * t, jnp.full((3, A), 0.5), jnp.ones(3), obs)
    task = jax.random.normal(jax.random.PRNGKey(2), (3, K))
    key = jax.random.PRNGKey(3)
    ps1, a_explore = agent.act(state, ps, obs, task, key, "explore")
    ps2, a_eval = agent.act(state, ps, obs, task, key, "eval")
    assert a_explore.shape == (3, A) and np.all(np.abs(a_explore) <= 1.0)
    np.testing.assert_array_equal(ps1.prev_action, a_explore)
    assert not np.allclose(ps1.rssm.mean, ps.rssm.mean)  # the filter moved with obs
    if source == "inferred":
        mean, _ = agent.infer_task(state.wm_params, ps.context)
        np.testing.assert_array_equal(ps2.task, mean)  # eval: the posterior mean of l
        assert not np.allclose(ps1.task, mean)  # explore: a sample
    _, a_other = agent.act(state, ps, obs, task + 2.0, key, "eval")
    assert (not np.allclose(a_other, a_eval)) == (source == "oracle")
    with pytest.raises(ValueError, match="mode='greedy'"):
        agent.act(state, ps, obs, task, key, "greedy")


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
    def losses(batch, noise_rows):
        wm_loss, (post, task, _) = agent.world_model_loss(state.wm_params, batch, key)
        # garbage posteriors (imagination starts) at the chosen rows
        garbage = 3.0 * jax.random.normal(jax.random.PRNGKey(3), post.stoch.shape)
        sel = noise_rows[None, :, None]
        post = post.replace(stoch=jnp.where(sel, garbage, post.stoch),
                            deter=jnp.where(sel, 1.0 + post.deter, post.deter))
        post = jax.tree_util.tree_map(jax.lax.stop_gradient, post)
        new, metrics = agent.behaviour_step(state, state.wm_params, post,
                                            jax.lax.stop_gradient(task), key, batch.mask)
        return (wm_loss, metrics["actor_loss"], metrics["value_loss"],
                new.actor_params, new.critic_params)

    pad = jnp.arange(cfg.seq_len) >= rows
    base = losses(batch, jnp.zeros(cfg.seq_len, bool))
    # garbage observations, rewards and states in the padded rows only
    junk = batch.replace(obs=jnp.where(pad[None, :, None], 7.0, batch.obs),
                         reward=jnp.where(pad[None], -9.0, batch.reward))
    same = losses(junk, pad)
    for a, b in zip(jax.tree_util.tree_leaves(base), jax.tree_util.tree_leaves(same),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    # the same garbage in the last valid row changes every loss
    last = jnp.arange(cfg.seq_len) == rows - 1
    junk_valid = batch.replace(obs=jnp.where(last[None, :, None], 7.0, batch.obs))
    other = losses(junk_valid, last)
    for i in range(3):
        assert float(other[i]) != float(base[i])
