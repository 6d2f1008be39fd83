"""The behaviour-learning options of the later Dreamers (AgentConfig.actor_dist, actor_grad,
actor_entropy, return_norm, reward_action, behavior): REINFORCE against a score-function
estimate, the return normalisation against NumPy, the mixed gradient's ends against the pure
ones, the reward head's action input, the bundles and their validation, the per-epoch
action-gradient diagnostics."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import abs_sum, behavior_setup

from hip_jax import experiments
from hip_jax.config import BEHAVIORS, AgentConfig
from hip_jax.model import behavior, losses
from hip_jax.model.agent import Agent
from hip_jax.model.rssm import WorldModel, features

OBS, A = 5, 2


@pytest.mark.parametrize("kind", ["bounded_normal", "tanh_normal"])
def test_reinforce_gradient_is_the_score_function_estimate(kind):
    """d/d(mean, std) of mean(log pi(a) * (R - b) / scale) equals the score-function estimate
    written out in NumPy, and approaches the exact gradient of E[R]."""
    rng = np.random.default_rng(0)
    n, mu, sigma, c, b = 200_000, 0.3, 0.4, 0.8, -0.3
    raw = (mu + sigma * rng.normal(size=(n, 1, 1))).astype(np.float32)
    ret = -((raw[..., 0] - c) ** 2)  # [n, 1]: the return of each sample

    def objective(mean, std, scale):
        m = jnp.broadcast_to(mean, raw.shape)
        s = jnp.broadcast_to(std, raw.shape)
        obj, _ = losses.policy_objective(kind, "reinforce", 0.1, 0.0, jnp.asarray(ret),
                                         jnp.full_like(ret, b), jnp.asarray(raw), m, s, scale)
        return jnp.mean(obj)

    g_mu, g_sigma = jax.grad(objective, argnums=(0, 1))(jnp.float32(mu), jnp.float32(sigma), 1.0)
    x, adv = raw[..., 0].astype(np.float64), ret.astype(np.float64) - b
    np.testing.assert_allclose(g_mu, np.mean((x - mu) / sigma**2 * adv), rtol=1e-3)
    np.testing.assert_allclose(
        g_sigma, np.mean(((x - mu) ** 2 / sigma**3 - 1 / sigma) * adv), rtol=1e-3)
    # E[-(x - c)^2] = -(mu - c)^2 - sigma^2: d/dmu = -2 (mu - c), d/dsigma = -2 sigma
    np.testing.assert_allclose(g_mu, -2 * (mu - c), rtol=0.05)
    np.testing.assert_allclose(g_sigma, -2 * sigma, rtol=0.05)
    # a return scale divides the advantage
    g_half = jax.grad(objective)(jnp.float32(mu), jnp.float32(sigma), jnp.float32(2.0))
    np.testing.assert_allclose(g_half, g_mu / 2, rtol=1e-5)


def test_entropy_bonus_pushes_the_std_up():
    raw = jnp.zeros((4, 3, 2))
    for kind in ("tanh_normal", "trunc_normal", "bounded_normal"):
        def objective(std, kind=kind):
            obj, m = losses.policy_objective(kind, "dynamics", 0.1, 3e-4, jnp.zeros((4, 3)),
                                             jnp.zeros((4, 3)), raw, jnp.zeros((4, 3, 2)),
                                             jnp.full((4, 3, 2), std), 1.0)
            return jnp.mean(obj)
        assert float(jax.grad(objective)(0.5)) > 0, kind


def test_return_normalisation_matches_numpy():
    cfg = dataclasses.replace(AgentConfig.preset("tiny"), return_norm="percentile",
                              return_norm_decay=0.9)
    rng = np.random.default_rng(1)
    norm = behavior.init_norm(cfg)
    lo = hi = 0.0
    for i in range(4):
        ret = rng.normal(size=(5, 12)) * (10 + 20 * i)
        mask = (rng.uniform(size=12) > 0.3).astype(np.float32)
        share = mask * 12 / mask.sum()
        scale, norm = behavior.return_scale(cfg, norm, jnp.asarray(ret, jnp.float32),
                                          jnp.asarray(share))
        valid = ret[:, mask > 0]
        lo = 0.9 * lo + 0.1 * np.percentile(valid, 5)
        hi = 0.9 * hi + 0.1 * np.percentile(valid, 95)
        np.testing.assert_allclose([norm["lo"], norm["hi"]], [lo, hi], rtol=1e-4)
        np.testing.assert_allclose(scale, max(1.0, hi - lo), rtol=1e-4)
    # no valid start: the statistics stay; tiny returns: the scale is 1
    same, norm2 = behavior.return_scale(cfg, norm, jnp.ones((5, 12)), jnp.zeros(12))
    np.testing.assert_allclose([norm2["lo"], norm2["hi"]], [norm["lo"], norm["hi"]])
    s, _ = behavior.return_scale(cfg, behavior.init_norm(cfg), jnp.full((5, 12), 0.01),
                               jnp.ones(12))
    assert float(s) == 1.0
    none = dataclasses.replace(cfg, return_norm="none")
    assert behavior.init_norm(none) == {}
    assert behavior.return_scale(none, {}, None, None) == (1.0, {})


@pytest.fixture(scope="module")
def setup():
    return behavior_setup()


def _actor_grads(setup, **options):
    cfg, agent, state, start, task = setup
    c = dataclasses.replace(cfg, **options)
    fn = jax.jit(jax.grad(lambda p: losses.actor_loss(
        p, state.wm_params, state.target_params, start, task, jax.random.PRNGKey(2), cfg=c,
        model=agent.model, actor=agent.actor, critic=agent.critic)[0]))
    return jax.tree_util.tree_leaves(fn(state.actor_params))


def test_mixed_actor_gradient_reaches_both_ends(setup):
    dyn = _actor_grads(setup)
    rf = _actor_grads(setup, actor_grad="reinforce")
    both_1 = _actor_grads(setup, actor_grad="both", actor_grad_mix=1.0)
    both_0 = _actor_grads(setup, actor_grad="both", actor_grad_mix=0.0)
    for a, b in zip(dyn, both_1, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-8)
    for a, b in zip(rf, both_0, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-8)
    assert max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(dyn, rf, strict=True)) > 1e-6


def test_reward_head_reads_the_action_when_asked(setup):
    cfg, _, _, start, task = setup
    c = dataclasses.replace(cfg, reward_action=True)
    agent = Agent(c, OBS, A)
    state = agent.init(jax.random.PRNGKey(0))
    feat = jnp.concatenate([start.stoch, start.deter], -1)
    reward = lambda a: agent.model.apply(state.wm_params, feat, task, a,
                                         method=WorldModel.reward).sum()
    assert float(jnp.abs(jax.grad(reward)(jnp.zeros((12, A)))).sum()) > 0
    with pytest.raises(ValueError, match="reward_action=True"):
        agent.model.apply(state.wm_params, feat, task, method=WorldModel.reward)
    # the diagnostics see the direct path: the reward part of dJ/da is nonzero at once
    out = jax.jit(lambda k: losses.action_gradients(
        state.actor_params, state.wm_params, state.target_params, start, task, k, cfg=c,
        model=agent.model, actor=agent.actor, critic=agent.critic))(jax.random.PRNGKey(3))
    assert float(out["imag_grad_reward"]) > 0 and float(out["imag_grad_value"]) > 0
    assert all(-1.0 <= float(out[k]) <= 1.0 for k in
               ("imag_outward", "imag_outward_reward", "imag_outward_value"))


def test_action_gradient_split_adds_up_to_the_whole(setup):
    """The reward and value parts are the gradients of the two halves of V_lambda: with the
    values stop-gradient (or the rewards), computed here the long way, by two grads."""
    cfg, agent, state, start, task = setup
    kw = dict(cfg=cfg, model=agent.model, actor=agent.actor, critic=agent.critic)
    key = jax.random.PRNGKey(4)
    zero = jnp.zeros((cfg.horizon, 12, A))

    def part(delta, split):
        ro = losses.imagined_returns(state.actor_params, state.wm_params, state.target_params,
                                     start, task, key, delta=delta, split=split, **kw)
        return jnp.mean(ro.weight * ro.returns)

    g_r = jax.grad(part)(zero, 1.0)[:-1]
    g_v = jax.grad(part)(zero, 0.0)[:-1]
    g = jax.grad(lambda d: part(d, None))(zero)[:-1]
    np.testing.assert_allclose(g_r + g_v, g, rtol=1e-4, atol=1e-9)
    out = losses.action_gradients(state.actor_params, state.wm_params, state.target_params,
                                  start, task, key, **kw)
    np.testing.assert_allclose(out["imag_grad_reward"], jnp.mean(jnp.abs(g_r)), rtol=1e-4)
    np.testing.assert_allclose(out["imag_grad_value"], jnp.mean(jnp.abs(g_v)), rtol=1e-4)


def test_behavior_bundles_set_their_fields_and_bad_values_are_named():
    for name, fields in BEHAVIORS.items():
        cfg = experiments.build("halfcheetah", "hip", "tiny", [f"agent.behavior={name}"])
        assert cfg.agent.behavior == name
        assert all(getattr(cfg.agent, k) == v for k, v in fields.items())
        # later overrides refine the bundle; earlier ones are replaced by it
        later = experiments.build("halfcheetah", "hip", "tiny",
                                  ["agent.actor_entropy=0.5", f"agent.behavior={name}",
                                   "agent.return_norm_decay=0.5"])
        assert later.agent.actor_entropy == fields["actor_entropy"]
        assert later.agent.return_norm_decay == 0.5
    # the adopted variant (stage 4 of the behaviour search) is v3_tanh's overrides exactly,
    # with Dreamer v1's acting noise, which it was measured with
    adopted = experiments.build("halfcheetah", "hip", "tiny", ["agent.behavior=dreamerv3_tanh"])
    measured = experiments.build("halfcheetah", "hip", "tiny",
                                 ["agent.behavior=dreamerv3", "agent.actor_dist=tanh_normal",
                                  "agent.expl_noise=0.3"])
    assert adopted.agent == dataclasses.replace(measured.agent, behavior="dreamerv3_tanh")
    # DreamerV3 acts with the policy's sample (agent.py policy); the others add Normal(0, 0.3)
    assert {n: f["expl_noise"] for n, f in BEHAVIORS.items()} == dict(
        dreamerv1=0.3, dreamerv2=0.3, dreamerv3=0.0, dreamerv3_tanh=0.3)
    for item, name in (("agent.behavior=dreamerv9", "behavior"),
                       ("agent.actor_dist=gamma", "actor_dist"),
                       ("agent.actor_grad=both_ways", "actor_grad"),
                       ("agent.return_norm=minmax", "return_norm"),
                       ("agent.actor_entropy=-1", "actor_entropy"),
                       ("agent.actor_grad_mix=1.5", "actor_grad_mix"),
                       ("agent.return_norm_decay=1", "return_norm_decay"),
                       ("agent.reward_action=maybe", "reward_action")):
        with pytest.raises(ValueError, match=name):
            experiments.build("halfcheetah", "hip", "tiny", [item])


def test_reinforce_baseline_from_the_rollout_is_the_target_critic_recomputed(setup):
    """``actor_loss`` takes the REINFORCE baseline of steps 1..H-2 from the rollout's target
    values (the same critic, parameters and inputs) and computes only the start's anew: its loss
    and actor gradients equal the objective built the long way, with the target critic
    evaluated at every state where an action was taken."""
    cfg, _, _, start, task = setup
    c = dataclasses.replace(cfg, **BEHAVIORS["dreamerv3_tanh"])
    agent = Agent(c, OBS, A)
    state = agent.init(jax.random.PRNGKey(0))
    kw = dict(cfg=c, model=agent.model, actor=agent.actor, critic=agent.critic)
    key = jax.random.PRNGKey(5)

    def long_way(p):
        ro = losses.imagined_returns(jax.lax.stop_gradient(p), state.wm_params,
                                     state.target_params, start, task, key, **kw)
        scale, _ = behavior.return_scale(c, behavior.init_norm(c), ro.returns, ro.share)
        feat_prev = jnp.concatenate([features(start)[None], ro.feat[:-2]], 0)
        task_prev = jnp.broadcast_to(task, feat_prev.shape[:2] + task.shape[-1:])
        mean, std = agent.actor.apply(p, feat_prev, task_prev)
        baseline = agent.critic.apply(state.target_params, feat_prev, task_prev)
        objective, _ = losses.policy_objective(
            c.actor_dist, c.actor_grad, c.actor_grad_mix, c.actor_entropy, ro.returns,
            baseline, ro.traj.raw[:-1], mean, std, scale)
        return -jnp.mean(ro.weight * objective)

    short = lambda p: losses.actor_loss(p, state.wm_params, state.target_params, start, task,
                                        key, **kw)[0]
    (l_ref, g_ref), (l_out, g_out) = (jax.jit(jax.value_and_grad(f))(state.actor_params)
                                      for f in (long_way, short))
    np.testing.assert_allclose(l_out, l_ref, rtol=1e-5, atol=1e-7)
    for a, b in zip(jax.tree_util.tree_leaves(g_out), jax.tree_util.tree_leaves(g_ref),
                    strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-8)
    assert abs_sum(g_out) > 0


def test_next_returns_are_dreamerv3s_lambda_return(setup):
    """``imag_returns="next"`` against DreamerV3's ``lambda_return`` (``dreamerv3/agent.py`` at
    e3f0224: ``interm = rew[:, 1:] + (1 - cont) * live * boot[:, 1:]``, then
    ``interm + live * cont * ret``), written out in float64 on the rollout's own rewards and
    values with the start state prepended (x_0), one return per action from the start on; the
    weights are DreamerV3's ``cumprod(disc * con) / disc`` divided by the start's ``con``;
    the actor's loss and gradients equal the objective built the long way, each action at x_k
    with the critic's ``v(x_k)`` as baseline, and the critic learns at x_0..x_{H-1}."""
    cfg, agent, state, start, task = setup
    c = dataclasses.replace(cfg, imag_returns="next", actor_grad="reinforce", actor_entropy=3e-4,
                            return_norm="percentile")
    kw = dict(cfg=c, model=agent.model, actor=agent.actor, critic=agent.critic)
    key, h, n = jax.random.PRNGKey(6), c.horizon, 12
    ro = jax.jit(lambda p: losses.imagined_returns(p, state.wm_params, state.target_params,
                                                   start, task, key, **kw))(state.actor_params)
    assert ro.returns.shape == ro.weight.shape == (h, n)
    v_start = agent.critic.apply(state.target_params, features(start), task)
    np.testing.assert_allclose(ro.start_value, v_start, rtol=1e-5, atol=1e-7)
    rew = np.concatenate([np.zeros((1, n)), np.asarray(ro.reward, np.float64)], 0).T
    val = np.concatenate([np.asarray(v_start, np.float64)[None],
                          np.asarray(ro.value, np.float64)], 0).T  # [N, H + 1]
    live, cont = np.full((n, h), c.discount), np.full((n, h), c.lambda_)
    interm = rew[:, 1:] + (1 - cont) * live * val[:, 1:]
    rets = [val[:, -1]]
    for t in reversed(range(h)):
        rets.append(interm[:, t] + live[:, t] * cont[:, t] * rets[-1])
    np.testing.assert_allclose(np.asarray(ro.returns).T, np.stack(rets[::-1][:-1], 1),
                               rtol=1e-5, atol=1e-5)
    con = np.full((n, h + 1), c.discount)  # contdisc: disc 1, the discount in con
    np.testing.assert_allclose(np.asarray(ro.weight).T, (np.cumprod(con, 1) / con[:, :1])[:, :h],
                               rtol=1e-6)

    def long_way(p):
        r = losses.imagined_returns(jax.lax.stop_gradient(p), state.wm_params,
                                    state.target_params, start, task, key, **kw)
        scale, _ = behavior.return_scale(c, behavior.init_norm(c), r.returns, r.share)
        at = jnp.concatenate([features(start)[None], r.feat[:-1]], 0)  # x_0..x_{H-1}
        task_at = jnp.broadcast_to(task, at.shape[:2] + task.shape[-1:])
        mean, std = agent.actor.apply(p, at, task_at)
        baseline = agent.critic.apply(state.target_params, at, task_at)
        objective, _ = losses.policy_objective(
            c.actor_dist, c.actor_grad, c.actor_grad_mix, c.actor_entropy, r.returns,
            baseline, r.traj.raw, mean, std, scale)
        return -jnp.mean(r.weight * objective), at

    short = lambda p: losses.actor_loss(p, state.wm_params, state.target_params, start, task,
                                        key, **kw)
    (l_ref, at), g_ref = jax.jit(jax.value_and_grad(long_way, has_aux=True))(state.actor_params)
    (l_out, aux), g_out = jax.jit(jax.value_and_grad(short, has_aux=True))(state.actor_params)
    np.testing.assert_allclose(l_out, l_ref, rtol=1e-5, atol=1e-7)
    for a, b in zip(jax.tree_util.tree_leaves(g_out), jax.tree_util.tree_leaves(g_ref),
                    strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-8)
    assert abs_sum(g_out) > 0
    np.testing.assert_allclose(aux.feat, at, rtol=1e-6)
    assert aux.returns.shape == aux.weight.shape == aux.task.shape[:2] == (h, n)


def test_imag_critic_online_bootstraps_from_the_critic_itself(setup):
    """``imag_critic="online"`` hands the critic's own parameters to imagination (DreamerV3's
    ``slowtar: False``), the default the target critic's; with the two apart, the returns
    differ, and the slow regulariser still reads the target critic."""
    from hip_jax.model import update

    cfg, agent, state, start, task = setup
    online = Agent(dataclasses.replace(cfg, imag_critic="online"), OBS, A)
    moved = state.replace(target_params=jax.tree_util.tree_map(lambda x: x + 0.1,
                                                                state.critic_params))
    assert update.imag_critic(online, moved) is moved.critic_params
    assert update.imag_critic(agent, moved) is moved.target_params
    kw = dict(cfg=cfg, model=agent.model, actor=agent.actor, critic=agent.critic)
    ret = jax.jit(lambda p: losses.imagined_returns(
        moved.actor_params, moved.wm_params, p, start, task, jax.random.PRNGKey(7), **kw).returns)
    assert float(jnp.max(jnp.abs(ret(moved.critic_params) - ret(moved.target_params)))) > 1e-4
