"""DreamerV3's world-model and critic options (AgentConfig.model and its fields): the
networks they build (LayerNorm / RMSNorm + SiLU, categorical latents, two-hot heads that start
at zero) with HiP's task input unchanged, a tiny update for every task source, the critic's EMA
regulariser, the bundle and its validation, and the paper preset pinned to its values."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import OBS, A, K, random_batch, tiny

from hip_jax import experiments
from hip_jax.config import MODELS, AgentConfig, Config
from hip_jax.model import heads, losses, policy, update
from hip_jax.model.agent import Agent
from hip_jax.model.networks import MLP, ScalarHead
from hip_jax.model.rssm import WorldModel, feature_size

V3 = AgentConfig.preset("tiny", model="dreamerv3", behavior="dreamerv3", pcont=True)
leaves = jax.tree_util.tree_leaves


# ---------------------------------------------------------------------------------------------
# Networks.


@pytest.mark.parametrize("norm,names", [("layer", {"scale", "bias"}), ("rms", {"scale"})])
def test_normalised_mlp_shapes(norm, names):
    mlp = MLP(2, 16, 3, norm=norm, act="silu")
    x = jnp.ones((4, 5, 7))
    params = mlp.init(jax.random.PRNGKey(0), x)["params"]
    norm_layer = "LayerNorm" if norm == "layer" else "RMSNorm"
    assert set(params) == {"Dense_0", f"{norm_layer}_0", "Dense_1", f"{norm_layer}_1", "Dense_2"}
    assert set(params[f"{norm_layer}_0"]) == names
    assert all(v.shape == (16,) for v in params[f"{norm_layer}_1"].values())
    assert mlp.apply({"params": params}, x).shape == (4, 5, 3)
    assert MLP(2, 16, norm=norm, act="silu").apply(
        MLP(2, 16, norm=norm, act="silu").init(jax.random.PRNGKey(0), x), x).shape == (4, 5, 16)
    # the default MLP has no normalisation layer: Dreamer v1's parameters
    assert set(MLP(2, 16, 3).init(jax.random.PRNGKey(0), x)["params"]) == {
        "Dense_0", "Dense_1", "Dense_2"}


@pytest.mark.parametrize("source,width", [("none", 0), ("inferred", V3.latent_task_size),
                                          ("oracle", K)])
def test_dreamerv3_networks_keep_the_task_input(source, width):
    cfg = dataclasses.replace(V3, task_source=source)
    agent = Agent(cfg, OBS, A, K)
    st = jax.eval_shape(agent.init, jax.random.PRNGKey(0))
    wm = st.wm_params["params"]
    z, d, h, u = cfg.stoch_size * cfg.latent_classes, cfg.deter_size, cfg.hidden_size, cfg.units
    assert feature_size(cfg) == z + d
    assert wm["img_in"]["kernel"].shape == (z + A + width, h)
    assert wm["img_in_norm"]["scale"].shape == wm["img_in_norm"]["bias"].shape == (h,)
    assert wm["img_out"]["kernel"].shape == (d + width, h) and "img_out_norm" in wm
    assert wm["obs_out"]["kernel"].shape == (d + cfg.encoder_units + width, h)
    assert wm["img_dist"]["kernel"].shape == wm["obs_dist"]["kernel"].shape == (h, z)
    assert wm["encoder"]["Dense_0"]["kernel"].shape == (OBS, cfg.encoder_units)
    assert "LayerNorm_1" in wm["encoder"]
    assert wm["decoder"]["Dense_0"]["kernel"].shape == (z + d + width, cfg.decoder_units)
    assert wm["decoder"]["Dense_2"]["kernel"].shape == (cfg.decoder_units, OBS)
    rew = wm["reward_head"]["MLP_0"]
    assert rew["Dense_0"]["kernel"].shape == (z + d + width, u)
    assert rew["Dense_2"]["kernel"].shape == (u, 255) and "LayerNorm_0" in rew
    assert wm["pcont_head"]["MLP_0"]["Dense_0"]["kernel"].shape == (z + d + width, u)
    critic = st.critic_params["params"]["MLP_0"]
    assert critic["Dense_0"]["kernel"].shape == (z + d + width, u)
    assert critic[f"Dense_{cfg.value_layers}"]["kernel"].shape == (u, 255)
    actor = st.actor_params["params"]["MLP_0"]
    assert actor["Dense_0"]["kernel"].shape == (z + d + width, u) and "LayerNorm_0" in actor
    if source == "inferred":
        assert "shared_norm" in wm["task_inference"]["set_encoder"]


def test_two_hot_heads_start_at_zero():
    agent = Agent(V3, OBS, A, K)
    state = agent.init(jax.random.PRNGKey(0))
    out = state.critic_params["params"]["MLP_0"][f"Dense_{V3.value_layers}"]
    assert float(jnp.abs(out["kernel"]).max()) == 0.0 and float(jnp.abs(out["bias"]).max()) == 0
    feat = jax.random.normal(jax.random.PRNGKey(1), (6, feature_size(V3)))
    task = jax.random.normal(jax.random.PRNGKey(2), (6, V3.latent_task_size))
    action = jnp.zeros((6, A))
    reward = agent.model.apply(state.wm_params, feat, task, action, method=WorldModel.reward)
    np.testing.assert_array_equal(reward, 0.0)
    np.testing.assert_array_equal(agent.critic.apply(state.critic_params, feat, task), 0.0)


# ---------------------------------------------------------------------------------------------
# The update, for every task source.


@pytest.mark.parametrize("source", ["inferred", "none", "oracle"])
def test_tiny_update_with_the_dreamerv3_model_is_finite(source):
    cfg = dataclasses.replace(V3, task_source=source)
    agent = Agent(cfg, OBS, A, K)
    state = agent.init(jax.random.PRNGKey(0))
    batch = random_batch(jax.random.PRNGKey(1))
    batch = batch.replace(terminal=batch.terminal.at[:, -1].set(1.0))
    step = jax.jit(functools.partial(update.update_step, agent))
    new, metrics = step(state, batch, jax.random.PRNGKey(2))
    for name in ("model_loss", "obs_loss", "reward_loss", "kl", "kl_loss", "kl_dyn", "kl_rep",
                 "prior_ent", "post_ent", "pcont_loss", "actor_loss", "value_loss",
                 "return_scale", "model_grad_norm", "value_grad_norm"):
        assert np.isfinite(float(metrics[name])), name
    assert all(np.isfinite(float(v)) for v in metrics.values())
    assert "prior_std" not in metrics
    assert float(metrics["kl_dyn"]) >= cfg.free_nats and float(metrics["kl_rep"]) >= 1.0
    for name in ("wm_params", "actor_params", "critic_params", "target_params"):
        old, now = leaves(getattr(state, name)), leaves(getattr(new, name))
        assert max(float(jnp.abs(x - y).max()) for x, y in zip(old, now, strict=True)) > 0
    # acting: the categorical filter and the actor, in both modes
    ps = policy.init_policy_state(agent, 3)
    assert ps.rssm.stoch.shape == (3, cfg.stoch_size * cfg.latent_classes)
    obs, task = jnp.ones((3, OBS)), jnp.ones((3, K))
    for mode in ("explore", "eval"):
        ps2, action = jax.jit(functools.partial(policy.act, agent, mode=mode))(
            new, ps, obs, task, jax.random.PRNGKey(3))
        assert action.shape == (3, A) and np.all(np.abs(np.asarray(action)) <= 1.0)
        onehot = np.asarray(ps2.rssm.stoch).reshape(3, cfg.stoch_size, cfg.latent_classes)
        np.testing.assert_array_equal(onehot.sum(-1), 1.0)


# ---------------------------------------------------------------------------------------------
# The critic's EMA regulariser.


@pytest.mark.parametrize("dist", ["normal", "symexp_twohot"])
def test_value_slowreg_regresses_the_target_critic(dist):
    cfg = tiny(value_dist=dist, value_slowreg=0.7)
    agent = Agent(cfg, OBS, A, K)
    state = agent.init(jax.random.PRNGKey(0))
    ks = jax.random.split(jax.random.PRNGKey(1), 5)
    t, n = cfg.horizon - 1, 6
    aux = losses.ActorAux(
        feat=jax.random.normal(ks[0], (t, n, feature_size(cfg))),
        task=jax.random.normal(ks[1], (t, n, cfg.latent_task_size)),
        returns=3.0 * jax.random.normal(ks[2], (t, n)),
        weight=jax.random.uniform(ks[3], (t, n)), metrics={}, norm={})
    # a target critic (the EMA) that differs from the critic
    target = jax.tree_util.tree_map(lambda p: p + 0.1 * jax.random.normal(ks[4], p.shape),
                                    state.critic_params)
    critic = agent.critic
    loss = lambda p, c, tp: losses.value_loss(p, aux, critic=critic, cfg=c, target_params=tp)
    without = dataclasses.replace(cfg, value_slowreg=0.0)
    slow = critic.apply(target, aux.feat, aux.task)  # the EMA critic's prediction: the target
    out = critic.apply(state.critic_params, aux.feat, aux.task, method=ScalarHead.raw)
    reg = np.mean(np.asarray(aux.weight) * np.asarray(heads.scalar_nll(dist, out, slow)))
    np.testing.assert_allclose(loss(state.critic_params, cfg, target)
                               - loss(state.critic_params, without, target), 0.7 * reg,
                               rtol=1e-4)
    if dist == "normal":
        value = np.asarray(critic.apply(state.critic_params, aux.feat, aux.task), np.float64)
        hand = np.mean(np.asarray(aux.weight) * 0.5 * (
            (value - np.asarray(aux.returns)) ** 2 + 0.7 * (value - np.asarray(slow)) ** 2))
        np.testing.assert_allclose(loss(state.critic_params, cfg, target), hand, rtol=1e-5)
        # at the EMA's own parameters the regulariser adds no gradient
        g = jax.grad(loss)(state.critic_params, cfg, state.critic_params)
        g0 = jax.grad(loss)(state.critic_params, without, state.critic_params)
        for x, y in zip(leaves(g), leaves(g0), strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-8)
    # no gradient reaches the target critic
    g_target = jax.grad(loss, argnums=2)(state.critic_params, cfg, target)
    assert all(float(jnp.abs(x).max()) == 0.0 for x in leaves(g_target))
    # without the regulariser the loss needs no config and no target critic
    plain = losses.value_loss(state.critic_params, aux, critic=critic)
    assert float(plain) == float(loss(state.critic_params, without, target))
    if dist == "symexp_twohot":
        ret = np.mean(np.asarray(aux.weight) * np.asarray(heads.scalar_nll(dist, out,
                                                                           aux.returns)))
        np.testing.assert_allclose(plain, ret, rtol=1e-5)


# ---------------------------------------------------------------------------------------------
# The bundle, its validation and the pinned paper preset.


def test_model_bundles_set_their_fields_and_pair_with_the_actor():
    assert all(getattr(AgentConfig(), k) == v for k, v in MODELS["dreamerv1"].items())
    for name, fields in MODELS.items():
        cfg = experiments.build("halfcheetah", "hip", "tiny", [f"agent.model={name}"]).agent
        assert cfg.model == name and all(getattr(cfg, k) == v for k, v in fields.items())
        assert cfg == AgentConfig.preset("tiny", model=name)
        # later overrides refine the bundle; earlier ones are replaced by it
        later = experiments.build("halfcheetah", "hip", "tiny",
                                  ["agent.free_nats=0.5", f"agent.model={name}",
                                   "agent.latent_classes=4"]).agent
        assert later.free_nats == fields["free_nats"] and later.latent_classes == 4
    both = experiments.build("halfcheetah", "oracle", "tiny",
                             ["agent.model=dreamerv3", "agent.behavior=dreamerv3_tanh"]).agent
    assert both.task_source == "oracle" and both.deter_size == AgentConfig.preset("tiny").deter_size
    assert all(getattr(both, k) == v for k, v in MODELS["dreamerv3"].items())
    # DreamerV3's imagination loss (configs.yaml imag_loss slowtar False; agent.py lambda_return)
    assert (both.imag_critic, both.imag_returns) == ("online", "next")
    assert (both.actor_grad, both.return_norm, both.actor_dist) == (
        "reinforce", "percentile", "tanh_normal")
    # a registry entry's own fields win over its bundle
    entry = experiments._entry("x", dict(env="halfcheetah", agent=dict(
        model="dreamerv3", free_nats=2.0)), "x.toml")
    assert entry.config.agent.latent == "categorical" and entry.config.agent.free_nats == 2.0


def test_config_json_lists_the_model_fields_only_when_they_are_set():
    plain = Config().to_dict()["agent"]
    assert "model" not in plain and "latent" not in plain and "free_nats" in plain
    cfg = Config(agent=AgentConfig.preset("tiny", model="dreamerv3"))
    d = cfg.to_dict()
    assert d["agent"]["model"] == "dreamerv3" and d["agent"]["latent"] == "categorical"
    assert Config.from_dict(d) == cfg and Config.from_dict(Config().to_dict()) == Config()


@pytest.mark.parametrize("field,value,allowed", [
    ("model", "dreamerv9", "('dreamerv1', 'dreamerv3')"),
    ("latent", "discrete", "('gaussian', 'categorical')"),
    ("norm", "batch", "('none', 'layer', 'rms')"), ("activation", "relu", "('elu', 'silu')"),
    ("reward_dist", "twohot", "('normal', 'symexp_twohot')"),
    ("value_dist", "mse", "('normal', 'symexp_twohot')"),
    ("kl_loss", "free", "('balanced', 'split')"), ("twohot_bins", 254, "odd integer >= 3"),
    ("twohot_bins", 1, "odd integer >= 3"), ("latent_classes", 1, ">= 2"),
    ("unimix", 1.0, "[0, 1)"), ("unimix", -0.1, "[0, 1)"), ("kl_dyn_scale", -1.0, ">= 0"),
    ("kl_rep_scale", float("inf"), ">= 0"), ("value_slowreg", -0.5, ">= 0"),
    ("symlog_obs", 1, "true or false"), ("head_zero_init", "yes", "true or false"),
    ("imag_critic", "slow", "('target', 'online')"), ("imag_returns", "v3", "('arrival', 'next')"),
])
def test_model_options_reject_bad_values(field, value, allowed):
    with pytest.raises(ValueError) as err:
        tiny(**{field: value})
    assert str(err.value).startswith(f"AgentConfig.{field}={value!r} is invalid: allowed")
    assert allowed in str(err.value)
    text = "maybe" if field in ("symlog_obs", "head_zero_init") else value  # the CLI's bools
    with pytest.raises(ValueError, match=f"{field}=.*is invalid: allowed"):
        experiments.build("halfcheetah", "hip", "tiny", [f"agent.{field}={text}"])


# Today's paper preset, field by field: any change of a default (or a new field) fails here.
PAPER = dict(
    task_source="inferred", latent_task_size=20, set_encoder_units=240, context_size=20,
    context_padding="mask", task_forgetting=1.0, task_prior_mean=0.0, task_prior_var=1.0,
    task_min_var=0.0001, deter_size=200, stoch_size=30, hidden_size=200, min_std=0.1,
    encoder_layers=2, encoder_units=400, decoder_layers=2, decoder_units=400, units=400,
    reward_layers=2, value_layers=3, actor_layers=4, actor_init_std=5.0, actor_mean_scale=5.0,
    actor_min_std=0.0001, model_lr=0.0006, actor_lr=8e-05, value_lr=8e-05, grad_clip=100.0,
    adam_eps=1e-07, free_nats=3.0, kl_scale=1.0, kl_balance=0.8, reward_loss_scale=1.0,
    discount=0.99, lambda_=0.95, horizon=15, target_update="soft", target_tau=0.05,
    target_period=100, expl_noise=0.3, behavior="dreamerv1", actor_dist="tanh_normal",
    actor_entropy=0.0, actor_grad="dynamics", actor_grad_mix=0.1, return_norm="none",
    return_norm_decay=0.99, reward_action=False, pcont=False, pcont_scale=10.0, pcont_layers=3,
    batch_size=50, seq_len=50, compute_dtype="float32", unroll=1,
    # DreamerV3's world-model and critic options, off (Dreamer v1)
    model="dreamerv1", symlog_obs=False, reward_dist="normal", value_dist="normal",
    twohot_bins=255, head_zero_init=False, latent="gaussian", latent_classes=32, unimix=0.01,
    norm="none", activation="elu", kl_loss="balanced", kl_dyn_scale=0.5, kl_rep_scale=0.1,
    value_slowreg=0.0, imag_critic="target", imag_returns="arrival",
)
# What the smaller presets change on top of it.
SMALLER = dict(
    tiny=dict(latent_task_size=8, set_encoder_units=32, context_size=8, deter_size=32,
              stoch_size=8, hidden_size=32, encoder_units=64, decoder_units=64, units=64,
              value_layers=2, actor_layers=2, horizon=5, batch_size=8, seq_len=16),
    smoke=dict(latent_task_size=8, set_encoder_units=64, context_size=10, deter_size=64,
               stoch_size=16, hidden_size=64, encoder_units=128, decoder_units=128, units=128,
               value_layers=2, actor_layers=2, model_lr=0.001, actor_lr=0.0002,
               value_lr=0.0002, horizon=10, batch_size=16, seq_len=32),
)


def test_paper_preset_is_pinned():
    assert dataclasses.asdict(AgentConfig.preset("paper")) == PAPER
    assert AgentConfig.preset("paper") == AgentConfig()
    for name, changes in SMALLER.items():
        assert dataclasses.asdict(AgentConfig.preset(name)) == {**PAPER, **changes}, name
