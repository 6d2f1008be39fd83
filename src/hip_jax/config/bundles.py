"""The named overlays of the configuration, in one place (DreamerV3's ``configs.yaml`` is the
model: the dataclass defaults are the base, the paper's settings, and each name below an overlay
on it):

- ``PRESETS`` (``--preset``): sizes and protocol, the agent's and the training loop's side by
  side (``AgentConfig`` and ``TrainConfig`` fields); ``paper`` is the base itself;
- ``BEHAVIORS`` (``agent.behavior``): the actor's objective;
- ``MODELS`` (``agent.model``): the world model's and critic's recipe.

Setting ``behavior`` or ``model`` (an override, a registry entry, a
preset argument) sets every field of its bundle; overrides given later win. The two bundles
share no field, so ``agent.model=dreamerv3 agent.behavior=dreamerv3`` is DreamerV3's world
model, critic and actor together (``dreamerv3_tanh`` with Dreamer v1's tanh-Normal).
"""

from __future__ import annotations

from typing import Any

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "paper": dict(agent={}, train={}),
    # A few minutes on two CPU cores (``make run``): small networks, the paper's structure, 4
    # environments per seed at the paper's train ratio, short episodes, evaluation every 2 epochs.
    "smoke": dict(
        agent=dict(latent_task_size=8, set_encoder_units=64, context_size=10, deter_size=64,
                   stoch_size=16, hidden_size=64, encoder_units=128, decoder_units=128,
                   units=128, value_layers=2, actor_layers=2, batch_size=16, seq_len=32,
                   horizon=10, model_lr=1e-3, actor_lr=2e-4, value_lr=2e-4),
        train=dict(num_envs=4, train_steps=25, seed_steps=2_000, env_steps=40_000,
                   eval_every=2, eval_episodes=4, episode_length=500)),
    # The smallest shapes, for tests: a jitted update compiles in well under a minute on a CPU.
    "tiny": dict(
        agent=dict(latent_task_size=8, set_encoder_units=32, context_size=8, deter_size=32,
                   stoch_size=8, hidden_size=32, encoder_layers=2, encoder_units=64,
                   decoder_layers=2, decoder_units=64, units=64, reward_layers=2,
                   value_layers=2, actor_layers=2, batch_size=8, seq_len=16, horizon=5),
        train=dict(num_envs=2, train_steps=2, seed_steps=80, env_steps=480, eval_every=2,
                   eval_episodes=2, episode_length=40)),
}

# Named bundles of the behaviour-learning options (``AgentConfig.behavior``), acting included
# (``expl_noise``: the Normal noise added to the policy's sample in the environment). "dreamerv1"
# is the paper's behaviour (every option at its default).
BEHAVIORS: dict[str, dict[str, Any]] = {
    "dreamerv1": dict(actor_dist="tanh_normal", actor_entropy=0.0, actor_grad="dynamics",
                      actor_grad_mix=0.1, return_norm="none", reward_action=False,
                      expl_noise=0.3),
    # DreamerV2's continuous-control actor (configs.yaml: actor dist auto -> trunc_normal,
    # actor_grad auto -> dynamics, dmc_proprio actor_ent 1e-4); acting keeps Dreamer v1's noise
    "dreamerv2": dict(actor_dist="trunc_normal", actor_entropy=1e-4, actor_grad="dynamics",
                      actor_grad_mix=0.1, return_norm="none", reward_action=False,
                      expl_noise=0.3),
    # DreamerV3's actor (configs.yaml: policy_dist_cont bounded_normal, imag_loss actent 3e-4,
    # retnorm perc 5/95 rate 0.01, ac_grads False: REINFORCE), acting with the policy's sample
    # (agent.py policy: no added noise; since 2026-12-24, results/dmc-single-task/imag-returns/)
    "dreamerv3": dict(actor_dist="bounded_normal", actor_entropy=3e-4, actor_grad="reinforce",
                      actor_grad_mix=0.1, return_norm="percentile", reward_action=False,
                      expl_noise=0.0),
    # Not a published Dreamer: DreamerV3's actor objective on Dreamer v1's tanh-Normal, a
    # deviation from the paper adopted by measurement (results/behavior-search/,
    # stage 4): the only variant that takes the Oracle out of the saturated-pose trap on the
    # target-velocity pair entry (smoke preset, 3 seeds, 200k env steps: target 0 -80 with
    # mean |a| 0.35, target 2 -340, standing still -1 and -1,000; Dreamer v1 -257 with |a| 0.88
    # and -889). Slower than Dreamer v1 on HalfCheetah forwards at 40k, so no preset uses it.
    "dreamerv3_tanh": dict(actor_dist="tanh_normal", actor_entropy=3e-4, actor_grad="reinforce",
                           actor_grad_mix=0.1, return_norm="percentile", reward_action=False,
                           expl_noise=0.3),
}

# Named bundles of the world-model and critic options (``AgentConfig.model``). "dreamerv1" is
# the paper's model: every one of these fields at its default. Sizes (stoch_size, deter_size,
# units, layers) stay the preset's.
MODELS: dict[str, dict[str, Any]] = {
    "dreamerv1": dict(symlog_obs=False, reward_dist="normal", value_dist="normal",
                      twohot_bins=255, head_zero_init=False, latent="gaussian",
                      latent_classes=32, unimix=0.01, norm="none", activation="elu",
                      kl_loss="balanced", kl_dyn_scale=0.5, kl_rep_scale=0.1, free_nats=3.0,
                      value_slowreg=0.0, target_update="soft", target_tau=0.05,
                      imag_critic="target", imag_returns="arrival"),
    # DreamerV3's world model and critic (Hafner et al. 2023; the repository danijar/dreamerv3,
    # HEAD e3f0224 unless named): symlog inputs and targets (rssm.py Encoder symlog: True,
    # Decoder symlog_mse), symexp two-hot reward and value of 255 bins with zero-initialised
    # output layers (configs.yaml rewhead / value: output symexp_twohot, bins 255, outscale
    # 0.0), 32 x 32 categorical latents with 1% uniform mix (first release ec526b9
    # configs.yaml rssm: stoch 32, classes 32, unimix 0.01; HEAD: classes 64, size1m of
    # dmc_proprio: classes 4), LayerNorm + SiLU (ec526b9: norm layer, act silu; HEAD: norm rms),
    # the dyn / rep split with free bits 1 (ec526b9 loss_scales dyn 0.5, rep 0.1, dyn_loss /
    # rep_loss free 1.0; HEAD: dyn 1.0, rssm free_nats 1.0), and the critic regularised
    # towards its EMA (agent.py imag_loss slowreg 1.0; configs.yaml slowvalue rate 0.02,
    # every 1: our soft target critic with tau 0.02); the returns and the REINFORCE baseline
    # from the online critic (configs.yaml imag_loss slowtar: False; ``imag_critic="online"``)
    # and the return at a state counting the rewards after it (agent.py lambda_return
    # ``rew[:, 1:]``, ``adv = ret - tarval[:, :-1]``; ``imag_returns="next"``), both since
    # 2026-12-24 (results/dmc-single-task/imag-returns/: before, DreamerV2's target critic and
    # the reward of reaching a state in its return).
    "dreamerv3": dict(symlog_obs=True, reward_dist="symexp_twohot", value_dist="symexp_twohot",
                      twohot_bins=255, head_zero_init=True, latent="categorical",
                      latent_classes=32, unimix=0.01, norm="layer", activation="silu",
                      kl_loss="split", kl_dyn_scale=0.5, kl_rep_scale=0.1, free_nats=1.0,
                      value_slowreg=1.0, target_update="soft", target_tau=0.02,
                      imag_critic="online", imag_returns="next"),
}


def _bundle(kind: str, table: dict[str, dict[str, Any]], name: Any) -> dict[str, Any]:
    if not isinstance(name, str) or name not in table:
        raise ValueError(f"AgentConfig.{kind}={name!r} is invalid: allowed one of "
                         f"{tuple(table)}")
    return {**table[name], kind: name}


def behavior_fields(name: Any) -> dict[str, Any]:
    """The fields that the behaviour bundle ``name`` sets (``BEHAVIORS``), its name included."""
    return _bundle("behavior", BEHAVIORS, name)


def model_fields(name: Any) -> dict[str, Any]:
    """The fields that the model bundle ``name`` sets (``MODELS``), its name included."""
    return _bundle("model", MODELS, name)


def bundle_fields(fields: dict[str, Any]) -> dict[str, Any]:
    """The fields of the bundles that ``fields`` names (``behavior``, ``model``; default
    ``dreamerv1`` for both), then ``fields`` themselves: what a config built from ``fields``
    holds."""
    return {**behavior_fields(fields.get("behavior", "dreamerv1")),
            **model_fields(fields.get("model", "dreamerv1")), **fields}
