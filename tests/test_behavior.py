"""Behaviour learning: lambda-returns, actor head, gradient isolation, fixed l, target critic."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import abs_sum, behavior_setup

from hip_jax.config import AgentConfig
from hip_jax.model import behavior, losses
from hip_jax.model.agent import Agent
from hip_jax.model.rssm import WorldModel

OBS, A = 5, 2


def test_lambda_returns_match_a_python_loop():
    rng = np.random.default_rng(0)
    h, n, lam = 9, 4, 0.9
    reward, value = rng.normal(size=(h, n)), rng.normal(size=(h, n))
    disc = rng.uniform(0.5, 1.0, size=(h, n))
    boot = rng.normal(size=n)
    ref = np.zeros((h, n))
    nxt_ret, nxt_val = boot, boot
    for t in reversed(range(h)):
        ref[t] = reward[t] + disc[t] * ((1 - lam) * nxt_val + lam * nxt_ret)
        nxt_ret, nxt_val = ref[t], value[t]
    f = lambda x: jnp.asarray(x, jnp.float32)
    out = behavior.lambda_returns(f(reward), f(value), f(disc), f(boot), lam)
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-5)
    # lambda = 1: discounted Monte-Carlo return; lambda = 0: one-step TD targets.
    mc = behavior.lambda_returns(f(reward), f(value), f(disc), f(boot), 1.0)
    np.testing.assert_allclose(mc[-1], reward[-1] + disc[-1] * boot, rtol=1e-5)
    np.testing.assert_allclose(mc[0], reward[0] + disc[0] * mc[1], rtol=1e-5)
    td = behavior.lambda_returns(f(reward), f(value), f(disc), f(boot), 0.0)
    np.testing.assert_allclose(td[:-1], reward[:-1] + disc[:-1] * value[1:], rtol=1e-5,
                               atol=1e-6)


@pytest.fixture(scope="module")
def actor_setup():
    cfg, agent, state, start, task = behavior_setup()

    def loss(actor_p, wm_p, target_p, start, task):
        return losses.actor_loss(actor_p, wm_p, target_p, start, task, jax.random.PRNGKey(2),
                                   cfg=cfg, model=agent.model, actor=agent.actor,
                                   critic=agent.critic)

    grad_fn = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2, 3, 4), has_aux=True))
    out = grad_fn(state.actor_params, state.wm_params, state.target_params, start, task)
    return cfg, agent, state, start, task, out


def test_actor_loss_only_trains_the_actor(actor_setup):
    _, _, state, _, _, ((_, _), grads) = actor_setup
    g_actor, g_wm, g_target, g_start, g_task = grads
    assert abs_sum(g_actor) > 0
    assert "task_inference" in state.wm_params["params"]  # set encoder is in the world model
    assert abs_sum(g_wm) == 0.0  # world model and set encoder untouched
    assert abs_sum(g_target) == 0.0
    assert abs_sum(g_start) == 0.0 and abs_sum(g_task) == 0.0


def test_l_is_fixed_over_the_horizon_and_weights_discount(actor_setup):
    cfg, _, _, _, task, ((loss, aux), _) = actor_setup
    h = cfg.horizon
    assert aux.task.shape == (h - 1,) + task.shape
    np.testing.assert_array_equal(aux.task, jnp.broadcast_to(task, aux.task.shape))
    np.testing.assert_allclose(aux.weight[:, 0], cfg.discount ** np.arange(h - 1), rtol=1e-6)
    np.testing.assert_allclose(loss, -np.mean(np.asarray(aux.weight * aux.returns)), rtol=1e-5)


def test_pcont_discounts_imagination_by_the_predicted_continuation(actor_setup):
    """With ``pcont=True`` the continuation model's mean replaces the constant discount: a head
    that predicts exactly ``discount`` gives the constant-discount loss, one that predicts
    termination everywhere stops the returns after the first imagined step."""
    cfg, agent, state, start, task, ((loss, aux), _) = actor_setup
    cfg_p = dataclasses.replace(cfg, pcont=True)
    agent_p = Agent(cfg_p, OBS, A)
    fresh = agent_p.init(jax.random.PRNGKey(0)).wm_params["params"]["pcont_head"]
    last = f"Dense_{cfg_p.pcont_layers}"

    def with_head(logit):
        out = dict(fresh["MLP_0"][last], kernel=jnp.zeros_like(fresh["MLP_0"][last]["kernel"]),
                   bias=jnp.full_like(fresh["MLP_0"][last]["bias"], logit))
        head = {"MLP_0": {**fresh["MLP_0"], last: out}}
        return {"params": {**state.wm_params["params"], "pcont_head": head}}

    fn = jax.jit(lambda wm, k: losses.actor_loss(
        state.actor_params, wm, state.target_params, start, task, k, cfg=cfg_p,
        model=agent_p.model, actor=agent_p.actor, critic=agent_p.critic))
    key = jax.random.PRNGKey(2)
    loss_p, aux_p = fn(with_head(float(np.log(cfg.discount / (1 - cfg.discount)))), key)
    np.testing.assert_allclose(aux_p.weight, aux.weight, rtol=1e-5)
    np.testing.assert_allclose(aux_p.returns, aux.returns, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(loss_p, loss, rtol=1e-4)
    loss_0, aux_0 = fn(with_head(-30.0), key)
    assert float(aux_0.metrics["imag_pcont"]) < 1e-12
    np.testing.assert_allclose(aux_0.weight[0], 1.0)
    assert float(jnp.max(aux_0.weight[1:])) < 1e-12
    # The returns collapse to the one-step imagined reward.
    reward = agent.model.apply(state.wm_params, aux_0.feat, aux_0.task, method=WorldModel.reward)
    np.testing.assert_allclose(aux_0.returns, reward, rtol=1e-4, atol=1e-5)


def test_value_loss_regresses_returns_and_only_trains_the_critic(actor_setup):
    _, agent, state, _, _, ((_, aux), _) = actor_setup
    fn = lambda p: losses.value_loss(p, aux, critic=agent.critic)
    loss, grads = jax.value_and_grad(fn)(state.critic_params)
    value = agent.critic.apply(state.critic_params, aux.feat, aux.task)
    ref = np.mean(np.asarray(aux.weight) * 0.5 * (np.asarray(value) - np.asarray(aux.returns)) ** 2)
    np.testing.assert_allclose(loss, ref, rtol=1e-5)
    assert abs_sum(grads) > 0
    # The targets carry no gradient into the actor's rollout.
    g_aux = jax.grad(lambda a: losses.value_loss(state.critic_params, a, critic=agent.critic))(
        aux)
    assert abs_sum(g_aux.returns) == 0.0


@pytest.mark.parametrize("mode", ["soft", "hard"])
def test_target_update(mode):
    cfg = dataclasses.replace(AgentConfig.preset("tiny"), target_update=mode, target_tau=0.05,
                              target_period=3)
    target, online = {"w": jnp.zeros(4)}, {"w": jnp.ones(4)}
    out = [behavior.update_target(target, online, jnp.int32(c), cfg)["w"][0] for c in (1, 2, 3, 6)]
    if mode == "soft":
        np.testing.assert_allclose(out, 0.05, rtol=1e-6)
    else:
        np.testing.assert_array_equal(out, [0.0, 0.0, 1.0, 1.0])
