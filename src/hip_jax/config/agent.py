"""The agent's hyperparameters: :class:`AgentConfig`, its presets and behaviour bundles.

Defaults follow the paper (Appendix B.3: set encoder 240 units, latent task of 20 dimensions,
context of N = 20 transitions, KL balancing, target critic) and Dreamer v1 for everything the
paper leaves to it (Hafner et al. 2020, ``dreamer.py`` ``define_config``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from hip_jax.config.fields import is_real, set_int

TASK_SOURCES = ("inferred", "none", "oracle")
CONTEXT_PADDINGS = ("mask", "zeros")
TARGET_UPDATES = ("soft", "hard")
COMPUTE_DTYPES = ("float32", "bfloat16")
ACTOR_DISTS = ("tanh_normal", "trunc_normal", "bounded_normal")  # hip_jax.model.action_dist
ACTOR_GRADS = ("dynamics", "reinforce", "both")
RETURN_NORMS = ("none", "percentile")


def _fail(name: str, value: Any, allowed: str) -> None:
    raise ValueError(f"AgentConfig.{name}={value!r} is invalid: allowed {allowed}")


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """Hyperparameters of HiP-Dreamer and its baselines.

    Task inference (paper section 3.1, Appendix B.1):
      task_source: ``"inferred"`` (HiP-Dreamer: ``l`` from the set encoder), ``"none"`` (vanilla
        Dreamer: no task input anywhere) or ``"oracle"`` (the environment's true task vector stands
        where ``l`` stands).
      latent_task_size: dimensions of ``l`` (paper: 20).
      set_encoder_units: width of the set encoder's shared and two separate layers (paper: 240).
      context_size: N, transitions in the context FIFO (paper: 20).
      context_padding: ``"mask"`` (missing transitions at an episode start contribute no
        precision) or ``"zeros"`` (the paper: zero-padded transitions are encoded like real ones).
      task_forgetting: in (0, 1]; the precision of a context transition of age k (0 = newest) is
        multiplied by ``task_forgetting ** k``. 1.0 is the paper's plain aggregation.
      task_prior_mean, task_prior_var: the Gaussian prior p_0(l) (elementwise).
      task_min_var: added to the softplus of the set encoder's variance output.

    HiP-RSSM (section 3.2; Dreamer v1 sizes): deter_size (GRU), stoch_size, hidden_size, min_std
    (std = softplus(x) + min_std); MLP observation encoder and decoder of ``*_layers`` x
    ``*_units`` ELU layers; reward, value and actor heads of ``units`` wide ELU layers.

    Optimisation: Adam with ``adam_eps``, learning rates, global-norm clipping ``grad_clip``.
    World-model loss: unit-variance Gaussian log-likelihoods of observation and reward (the reward
    term scaled by ``reward_loss_scale``), plus ``kl_scale`` times the DreamerV2-balanced KL
    (``kl_balance`` on the prior side) with ``free_nats`` applied to each balanced term.

    Behaviour (section 3.3): lambda-returns with ``discount``, ``lambda_`` over ``horizon``
    imagined steps; the critic target network is updated softly with ``target_tau`` every update
    (``target_update="soft"``) or copied every ``target_period`` updates (``"hard"``).
    Acting: Gaussian exploration noise of std ``expl_noise``, actions clipped to [-1, 1].

    Behaviour-learning options of the later Dreamers (:mod:`hip_jax.model.losses`,
    :mod:`hip_jax.model.action_dist`; every default is Dreamer v1's, the paper's):
      behavior: the named bundle of these options the config started from (``BEHAVIORS``;
        setting it, as an override or in a registry entry, sets the bundle's fields; later
        overrides win); ``"dreamerv1"`` is the paper's.
      actor_dist: ``"tanh_normal"`` (Dreamer v1), ``"trunc_normal"`` (DreamerV2, std in
        (0.1, 2.1)) or ``"bounded_normal"`` (DreamerV3, std in (0.1, 1)).
      actor_entropy: weight of the policy's entropy in the actor objective (Dreamer v1: 0;
        DreamerV2 ``actor_ent`` 1e-4 on DMC, DreamerV3 ``actent`` 3e-4).
      actor_grad: ``"dynamics"`` (analytic gradients of the lambda-returns through the world
        model, Dreamer v1), ``"reinforce"`` (score function with the target critic as baseline,
        DreamerV2 ``actor_grad: reinforce``, DreamerV3) or ``"both"``: ``actor_grad_mix`` times
        the dynamics objective plus ``1 - actor_grad_mix`` times REINFORCE (DreamerV2
        ``actor_grad_mix: 0.1``).
      return_norm: ``"none"`` or ``"percentile"``: the actor's returns (and advantages) are
        divided by ``max(1, S)``, S an EMA (decay ``return_norm_decay``, DreamerV3's rate 0.01)
        of the 95th minus the 5th percentile of the imagined lambda-returns (DreamerV3
        ``retnorm: {impl: perc, rate: 0.01, limit: 1.0, perclo: 5, perchi: 95}``).
      reward_action: the reward head reads the action that led to the state too,
        p(r_t | s_t, a_{t-1}, l), so that an action cost is a direct input (not in any Dreamer).

    Termination (Dreamer v1's ``pcont`` option, off by default as in Dreamer v1 and the paper):
    ``pcont=True`` adds a continuation head p(gamma_t | s_t, l) (a Bernoulli of ``pcont_layers``
    x ``units`` ELU layers) trained on ``discount * (1 - terminal_t)`` with weight
    ``pcont_scale``; imagination then discounts by its predicted mean instead of the constant
    ``discount``, so returns stop at predicted terminations (Hopper, Walker2d fall over).

    Data: ``batch_size`` sequences of ``seq_len`` steps per update.

    Speed (neither changes the algorithm; bfloat16 changes its rounding): ``compute_dtype``
    ``"float32"`` (default) or ``"bfloat16"``, DreamerV3's mixed precision: every dense layer
    (MLPs, heads, RSSM cell, GRU, set encoder) computes in bfloat16 with float32 parameters,
    while optimiser states, gradients, losses, log-probabilities, KLs, lambda-returns, the task
    aggregation, stds and the RSSM state stay float32 (``hip_jax.model.networks``); no loss scaling.
    ``unroll`` (>= 1, default 1): the unroll factor of the
    ``lax.scan`` of filtering (``rssm.observe``), imagination (``rssm.imagine``) and the
    lambda-returns, so that XLA can fuse several steps (same results to float tolerance).
    """

    # Task inference.
    task_source: str = "inferred"
    latent_task_size: int = 20
    set_encoder_units: int = 240
    context_size: int = 20
    context_padding: str = "mask"
    task_forgetting: float = 1.0
    task_prior_mean: float = 0.0
    task_prior_var: float = 1.0
    task_min_var: float = 1e-4
    # HiP-RSSM.
    deter_size: int = 200
    stoch_size: int = 30
    hidden_size: int = 200
    min_std: float = 0.1
    encoder_layers: int = 2
    encoder_units: int = 400
    decoder_layers: int = 2
    decoder_units: int = 400
    # Heads.
    units: int = 400
    reward_layers: int = 2
    value_layers: int = 3
    actor_layers: int = 4
    actor_init_std: float = 5.0
    actor_mean_scale: float = 5.0
    actor_min_std: float = 1e-4
    # Optimisation.
    model_lr: float = 6e-4
    actor_lr: float = 8e-5
    value_lr: float = 8e-5
    grad_clip: float = 100.0
    adam_eps: float = 1e-7
    # World-model loss.
    free_nats: float = 3.0
    kl_scale: float = 1.0
    kl_balance: float = 0.8
    reward_loss_scale: float = 1.0
    # Behaviour.
    discount: float = 0.99
    lambda_: float = 0.95
    horizon: int = 15
    target_update: str = "soft"
    target_tau: float = 0.05
    target_period: int = 100
    expl_noise: float = 0.3
    # Behaviour-learning options (defaults: Dreamer v1).
    behavior: str = "dreamerv1"
    actor_dist: str = "tanh_normal"
    actor_entropy: float = 0.0
    actor_grad: str = "dynamics"
    actor_grad_mix: float = 0.1
    return_norm: str = "none"
    return_norm_decay: float = 0.99
    reward_action: bool = False
    # Termination (Dreamer v1 ``pcont``).
    pcont: bool = False
    pcont_scale: float = 10.0
    pcont_layers: int = 3
    # Data.
    batch_size: int = 50
    seq_len: int = 50
    # Speed.
    compute_dtype: str = "float32"
    unroll: int = 1

    def __post_init__(self):
        if self.task_source not in TASK_SOURCES:
            _fail("task_source", self.task_source, f"one of {TASK_SOURCES}")
        if self.context_padding not in CONTEXT_PADDINGS:
            _fail("context_padding", self.context_padding, f"one of {CONTEXT_PADDINGS}")
        if self.target_update not in TARGET_UPDATES:
            _fail("target_update", self.target_update, f"one of {TARGET_UPDATES}")
        if self.compute_dtype not in COMPUTE_DTYPES:
            _fail("compute_dtype", self.compute_dtype, f"one of {COMPUTE_DTYPES}")
        for name, allowed in (("behavior", tuple(BEHAVIORS)), ("actor_dist", ACTOR_DISTS),
                              ("actor_grad", ACTOR_GRADS), ("return_norm", RETURN_NORMS)):
            if getattr(self, name) not in allowed:
                _fail(name, getattr(self, name), f"one of {allowed}")
        positive_ints = (
            "latent_task_size", "set_encoder_units", "context_size", "deter_size", "stoch_size",
            "hidden_size", "encoder_units", "decoder_units", "units", "horizon",
            "target_period", "batch_size", "seq_len", "unroll",
        )
        for name in positive_ints:
            set_int(self, name, 1)
        for name in ("pcont", "reward_action"):
            if not isinstance(getattr(self, name), bool):
                _fail(name, getattr(self, name), "true or false")
        for name in ("encoder_layers", "decoder_layers", "reward_layers", "value_layers",
                     "actor_layers", "pcont_layers"):
            set_int(self, name, 0)
        positive = (
            "task_prior_var", "task_min_var", "min_std", "actor_init_std", "actor_mean_scale",
            "actor_min_std", "model_lr", "actor_lr", "value_lr", "grad_clip", "adam_eps",
        )
        for name in positive:
            value = getattr(self, name)
            if not is_real(value) or not value > 0:
                _fail(name, value, "a finite number > 0")
        non_negative = ("free_nats", "kl_scale", "reward_loss_scale", "expl_noise",
                        "pcont_scale", "actor_entropy")
        for name in non_negative:
            value = getattr(self, name)
            if not is_real(value) or not value >= 0:
                _fail(name, value, "a finite number >= 0")
        if not is_real(self.task_prior_mean):
            _fail("task_prior_mean", self.task_prior_mean, "a finite number")
        for name in ("task_forgetting", "target_tau", "discount"):
            value = getattr(self, name)
            if not is_real(value) or not 0 < value <= 1:
                _fail(name, value, "a number in (0, 1]")
        if not is_real(self.return_norm_decay) or not 0 <= self.return_norm_decay < 1:
            _fail("return_norm_decay", self.return_norm_decay, "a number in [0, 1)")
        for name in ("kl_balance", "lambda_", "actor_grad_mix"):
            value = getattr(self, name)
            if not is_real(value) or not 0 <= value <= 1:
                _fail(name, value, "a number in [0, 1]")

    @staticmethod
    def preset(name: str, **overrides: Any) -> AgentConfig:
        """A named size preset, with optional field overrides.

        ``"paper"``: the paper's and Dreamer v1's sizes (the defaults). ``"tiny"``: small enough
        that a jitted update compiles in well under a minute on a laptop CPU (tests).
        """
        if name not in PRESETS:
            raise ValueError(f"unknown AgentConfig preset {name!r}: allowed {sorted(PRESETS)}")
        fields = {f.name for f in dataclasses.fields(AgentConfig)}
        bad = sorted(set(overrides) - fields)
        if bad:
            raise ValueError(f"unknown AgentConfig field(s) {bad}: allowed {sorted(fields)}")
        bundle = behavior_fields(overrides.get("behavior", PRESETS[name].get("behavior",
                                                                            "dreamerv1")))
        return AgentConfig(**{**PRESETS[name], **bundle, **overrides})


def behavior_fields(name: Any) -> dict[str, Any]:
    """The fields that the behaviour bundle ``name`` sets (``BEHAVIORS``), its name included."""
    if not isinstance(name, str) or name not in BEHAVIORS:
        _fail("behavior", name, f"one of {tuple(BEHAVIORS)}")
    return {**BEHAVIORS[name], "behavior": name}


# Named bundles of the behaviour-learning options (``AgentConfig.behavior``). "dreamerv1" is the
# paper's behaviour (every option at its default).
BEHAVIORS: dict[str, dict[str, Any]] = {
    "dreamerv1": dict(actor_dist="tanh_normal", actor_entropy=0.0, actor_grad="dynamics",
                      actor_grad_mix=0.1, return_norm="none", reward_action=False),
    # DreamerV2's continuous-control actor (configs.yaml: actor dist auto -> trunc_normal,
    # actor_grad auto -> dynamics, dmc_proprio actor_ent 1e-4)
    "dreamerv2": dict(actor_dist="trunc_normal", actor_entropy=1e-4, actor_grad="dynamics",
                      actor_grad_mix=0.1, return_norm="none", reward_action=False),
    # DreamerV3's actor (configs.yaml: policy_dist_cont bounded_normal, imag_loss actent 3e-4,
    # retnorm perc 5/95 rate 0.01, ac_grads False: REINFORCE)
    "dreamerv3": dict(actor_dist="bounded_normal", actor_entropy=3e-4, actor_grad="reinforce",
                      actor_grad_mix=0.1, return_norm="percentile", reward_action=False),
    # Not a published Dreamer: DreamerV3's actor objective on Dreamer v1's tanh-Normal, a
    # deviation from the paper adopted by measurement (issue 18, results/behaviour-search/,
    # stage 4): the only variant that takes the Oracle out of the saturated-pose trap on the
    # target-velocity pair entry (smoke preset, 3 seeds, 200k env steps: target 0 -80 with
    # mean |a| 0.35, target 2 -340, standing still -1 and -1,000; Dreamer v1 -257 with |a| 0.88
    # and -889). Slower than Dreamer v1 on HalfCheetah forwards at 40k, so no preset uses it.
    "dreamerv3_tanh": dict(actor_dist="tanh_normal", actor_entropy=3e-4, actor_grad="reinforce",
                           actor_grad_mix=0.1, return_norm="percentile", reward_action=False),
}

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "tiny": dict(
        latent_task_size=8, set_encoder_units=32, context_size=8, deter_size=32, stoch_size=8,
        hidden_size=32, encoder_layers=2, encoder_units=64, decoder_layers=2, decoder_units=64,
        units=64, reward_layers=2, value_layers=2, actor_layers=2, batch_size=8, seq_len=16,
        horizon=5,
    ),
    # A few minutes on two CPU cores (``make run``): small networks, the paper's structure.
    "smoke": dict(
        latent_task_size=8, set_encoder_units=64, context_size=10, deter_size=64, stoch_size=16,
        hidden_size=64, encoder_units=128, decoder_units=128, units=128, value_layers=2,
        actor_layers=2, batch_size=16, seq_len=32, horizon=10, model_lr=1e-3, actor_lr=2e-4,
        value_lr=2e-4,
    ),
}


# ------------------------------------------------------------------------------------------------
# Environment, training and run configuration (hip_jax.training.trainer; the command line).
