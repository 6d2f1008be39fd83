"""HiP-RSSM: Gaussian formulas, KL balancing, where the task enters, observe/imagine, the loss."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import np_kl

from hip_jax.config import AgentConfig
from hip_jax.model.networks import (
    Gaussian,
)
from hip_jax.model.rssm import (
    WorldModel,
    balanced_kl,
    features,
    imagine,
    model_loss,
    observe,
    pcont_nll,
    zero_state,
)

OBS, A, T, B, L = 4, 2, 3, 3, 6


def test_kl_balancing_value_and_gradients():
    rng = np.random.default_rng(1)
    pm, qm = (jnp.asarray(rng.normal(size=(4, 5, 3)) * 2, jnp.float32) for _ in range(2))
    ps, qs = (jnp.asarray(rng.uniform(0.2, 1.5, size=(4, 5, 3)), jnp.float32) for _ in range(2))
    mask = jnp.ones((4, 5)).at[0, 3:].set(0.0)
    kl_ref = np_kl(pm, ps, qm, qs)  # KL(post || prior), post = (pm, ps)
    mean_ref = (kl_ref * np.asarray(mask)).sum() / np.asarray(mask).sum()
    balance = 0.8

    def loss(post_mean, prior_mean, free):
        return balanced_kl(Gaussian(post_mean, ps), Gaussian(prior_mean, qs), mask, balance,
                           free)

    value_loss, value = loss(pm, qm, 0.0)
    np.testing.assert_allclose(value, mean_ref, rtol=1e-5)
    np.testing.assert_allclose(value_loss, mean_ref, rtol=1e-5)  # both terms equal in value
    plain = lambda a, b: balanced_kl(Gaussian(a, ps), Gaussian(b, qs), mask, 0.5, 0.0)[1]
    g_post, g_prior = jax.grad(plain, argnums=(0, 1))(pm, qm)
    b_post, b_prior = jax.grad(lambda a, b: loss(a, b, 0.0)[0], argnums=(0, 1))(pm, qm)
    np.testing.assert_allclose(b_prior, balance * g_prior, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(b_post, (1 - balance) * g_post, rtol=1e-5, atol=1e-7)
    # Under the free nats both terms are clipped: constant loss, no gradient.
    free = float(mean_ref) + 1.0
    clipped, _ = loss(pm, qm, free)
    np.testing.assert_allclose(clipped, free, rtol=1e-6)
    g = jax.grad(lambda a, b: loss(a, b, free)[0], argnums=(0, 1))(pm, qm)
    assert all(np.all(x == 0) for x in g)


@pytest.fixture(scope="module")
def setup():
    cfg = dataclasses.replace(AgentConfig.preset("tiny"), task_source="oracle")
    model = WorldModel(cfg, OBS)
    ks = jax.random.split(jax.random.PRNGKey(0), 5)
    obs = jax.random.normal(ks[0], (B, L, OBS))
    action = jnp.tanh(jax.random.normal(ks[1], (B, L, A)))
    reward = jax.random.normal(ks[2], (B, L))
    task = jnp.broadcast_to(jax.random.normal(ks[3], (B, 1, T)), (B, L, T))
    params = model.init(ks[4], obs[:, 0], action[:, 0], task[:, 0], None,
                        method=WorldModel.init_all)
    return cfg, model, params, obs, action, reward, task


def test_task_enters_transition_posterior_decoder_and_reward(setup):
    cfg, _, params, *_ = setup
    p = params["params"]
    s, d, h, e = cfg.stoch_size, cfg.deter_size, cfg.hidden_size, cfg.encoder_units
    assert p["img_in"]["kernel"].shape == (s + A + T, h)
    assert p["img_out"]["kernel"].shape == (d + T, h)
    assert p["obs_out"]["kernel"].shape == (d + e + T, h)
    assert p["decoder"]["Dense_0"]["kernel"].shape == (s + d + T, cfg.decoder_units)
    assert p["reward_head"]["MLP_0"]["Dense_0"]["kernel"].shape == (s + d + T, cfg.units)
    assert "task_inference" not in p


def test_observe_equals_a_step_by_step_filter(setup):
    cfg, model, params, obs, action, _, task = setup
    key = jax.random.PRNGKey(7)
    post, prior = jax.jit(lambda k: observe(model, params, obs, action, task, k))(key)
    assert post.deter.shape == (B, L, cfg.deter_size) and prior.mean.shape == (B, L,
                                                                                cfg.stoch_size)
    state = zero_state((B,), cfg)
    keys = jax.random.split(key, L)
    embed = model.apply(params, obs, method=WorldModel.embed)
    for t in range(L):
        state, pr = model.apply(params, state, action[:, t], embed[:, t], task[:, t], keys[t],
                                method=WorldModel.obs_step)
        np.testing.assert_allclose(post.stoch[:, t], state.stoch, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(prior.mean[:, t], pr.mean, rtol=1e-4, atol=1e-5)
    assert np.all(post.std >= cfg.min_std) and np.all(prior.std >= cfg.min_std)
    # The task conditions the posterior.
    post2, _ = observe(model, params, obs, action, task + 1.0, key)
    assert not np.allclose(post2.mean, post.mean)


def test_imagine_keeps_the_task_fixed(setup):
    cfg, model, params, obs, action, _, task = setup
    post, _ = observe(model, params, obs, action, task, jax.random.PRNGKey(1))
    start = jax.tree_util.tree_map(lambda x: x[:, -1], post)

    def policy(feat, tsk, k):
        raw = feat[..., :A] + tsk[..., :A] + jax.random.normal(k, feat.shape[:-1] + (A,))
        return jnp.tanh(raw), raw

    traj = imagine(model, params, start, task[:, 0], policy, jax.random.PRNGKey(2), 4)
    assert traj.states.deter.shape == (4, B, cfg.deter_size)
    assert traj.actions.shape == (4, B, A)
    np.testing.assert_allclose(traj.actions, jnp.tanh(traj.raw), rtol=1e-6)
    # a perturbation of the actions moves the rollout, and its gradient reaches the actions
    delta = jnp.zeros((4, B, A)).at[0].set(0.5)
    moved = imagine(model, params, start, task[:, 0], policy, jax.random.PRNGKey(2), 4, delta)
    np.testing.assert_allclose(moved.actions[0], traj.actions[0] + 0.5, rtol=1e-6)
    assert not np.allclose(moved.states.deter[0], traj.states.deter[0])
    np.testing.assert_array_equal(traj.tasks, jnp.broadcast_to(task[:, 0], (4, B, T)))
    assert not np.allclose(traj.states.deter[0], traj.states.deter[-1])


def test_model_loss_is_masked_and_trains_every_part(setup):
    cfg, model, params, obs, action, reward, task = setup
    key = jax.random.PRNGKey(3)
    mask = jnp.ones((B, L)).at[0, 4:].set(0.0)
    fn = jax.jit(jax.value_and_grad(
        lambda p, o, r: model_loss(model, p, o, action, r, mask, task, key), has_aux=True))
    (loss, aux), grads = fn(params, obs, reward)
    m = aux.metrics
    expect = m["obs_loss"] + m["reward_loss"] + m["kl_loss"]
    np.testing.assert_allclose(loss, expect, rtol=1e-6)
    assert float(m["kl_loss"]) >= cfg.free_nats - 1e-6
    # Every parameter group receives gradient (KL may be under the free nats: the posterior
    # and prior heads still learn through the reconstruction).
    for name, g in grads["params"].items():
        leaves = jax.tree_util.tree_leaves(g)
        assert sum(float(jnp.abs(x).sum()) for x in leaves) > 0, name
    # Values in masked rows (the end of a sequence) do not change the loss.
    (loss2, _), _ = fn(params, obs.at[0, 4:].set(99.0), reward.at[0, 4:].set(-99.0))
    np.testing.assert_allclose(loss2, loss, rtol=1e-6)
    # A sanity check of the reward term: unit-variance Gaussian NLL of the masked rows.
    reward_pred = model.apply(params, features(aux.post), task, method=WorldModel.reward)
    nll = 0.5 * (reward - reward_pred) ** 2 + 0.5 * np.log(2 * np.pi)
    np.testing.assert_allclose(m["reward_loss"], (nll * mask).sum() / mask.sum(), rtol=1e-5)


def test_pcont_head_is_a_task_conditioned_bernoulli_on_the_discounted_continuation(setup):
    cfg, model, params, obs, action, reward, task = setup
    assert not cfg.pcont and "pcont_head" not in params["params"]  # off by default (Dreamer v1)
    cfg_p = dataclasses.replace(cfg, pcont=True)
    model_p = WorldModel(cfg_p, OBS)
    params_p = model_p.init(jax.random.PRNGKey(5), obs[:, 0], action[:, 0], task[:, 0], None,
                            method=WorldModel.init_all)
    head = params_p["params"]["pcont_head"]["MLP_0"]
    s, d = cfg.stoch_size, cfg.deter_size
    assert head["Dense_0"]["kernel"].shape == (s + d + T, cfg.units)
    assert len(head) == cfg_p.pcont_layers + 1
    key = jax.random.PRNGKey(3)
    mask = jnp.ones((B, L)).at[0, 4:].set(0.0)
    terminal = jnp.zeros((B, L)).at[1, -1].set(1.0).at[0, 5].set(1.0)  # [0, 5] is masked
    fn = jax.jit(jax.value_and_grad(
        lambda p, term: model_loss(model_p, p, obs, action, reward, mask, task, key, term),
        has_aux=True))
    (loss, aux), grads = fn(params_p, terminal)
    m = aux.metrics
    np.testing.assert_allclose(
        loss, m["obs_loss"] + m["reward_loss"] + m["kl_loss"] + 10.0 * m["pcont_loss"], rtol=1e-6)
    # The term is the cross-entropy of sigmoid(logits) and discount * (1 - terminal), in float64.
    logits = np.asarray(model_p.apply(params_p, features(aux.post), task,
                                      method=WorldModel.pcont_logits), np.float64)
    target = cfg.discount * (1.0 - np.asarray(terminal, np.float64))
    prob = 1.0 / (1.0 + np.exp(-logits))
    ce = -(target * np.log(prob) + (1.0 - target) * np.log1p(-prob))
    np.testing.assert_allclose(m["pcont_loss"], (ce * mask).sum() / mask.sum(), rtol=1e-5)
    np.testing.assert_allclose(pcont_nll(jnp.float32(0.3), 0.2),
                               -(0.2 * np.log(1 / (1 + np.exp(-0.3)))
                                 + 0.8 * np.log(1 - 1 / (1 + np.exp(-0.3)))), rtol=1e-6)
    head_grad = jax.tree_util.tree_leaves(grads["params"]["pcont_head"])
    assert sum(float(jnp.abs(g).sum()) for g in head_grad) > 0
    # A valid terminal row changes the loss; a masked one does not.
    (loss_t, _), _ = fn(params_p, terminal.at[2, 2].set(1.0))
    (loss_m, _), _ = fn(params_p, terminal.at[0, 4].set(1.0))
    assert abs(float(loss_t) - float(loss)) > 1e-4
    np.testing.assert_allclose(loss_m, loss, rtol=1e-6)
    with pytest.raises(ValueError, match="terminal=None"):
        model_loss(model_p, params_p, obs, action, reward, mask, task, key)


def test_world_model_init_has_no_lapack_qr(setup):
    """Seed-vmapped initialisation must not run a batched LAPACK QR: on CPU two of them at once
    could deadlock jaxlib's thread pool (NOTES.md, "The CPU hang")."""
    cfg, model, _, obs, action, _, task = setup
    init = jax.vmap(lambda k: model.init(k, obs[:, 0], action[:, 0], task[:, 0], None,
                                         method=WorldModel.init_all))
    text = jax.jit(init).lower(jax.random.split(jax.random.PRNGKey(0), 2)).as_text()
    assert "gru" in str(jax.eval_shape(init, jax.random.split(jax.random.PRNGKey(0), 2)))
    assert "geqrf" not in text and "orgqr" not in text and "householder" not in text.lower()
