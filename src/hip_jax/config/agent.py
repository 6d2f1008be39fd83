"""The agent's hyperparameters: :class:`AgentConfig`, validated by a field table (``_RULES``);
its presets and named bundles (``PRESETS``, ``BEHAVIORS``, ``MODELS``) are the overlays of
:mod:`hip_jax.config.bundles`.

Defaults follow the paper (Appendix B.3: set encoder 240 units, latent task of 20 dimensions,
context of N = 20 transitions, KL balancing, target critic) and Dreamer v1 for everything the
paper leaves to it (Hafner et al. 2020, ``dreamer.py`` ``define_config``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from hip_jax.config.bundles import (
    BEHAVIORS,
    MODELS,
    PRESETS,
    behavior_fields,
    bundle_fields,
    model_fields,
)
from hip_jax.config.fields import (
    FINITE,
    NON_NEGATIVE,
    POSITIVE,
    UNIT,
    UNIT_OPEN_HIGH,
    UNIT_OPEN_LOW,
    boolean,
    fail,
    integer,
    one_of,
    validate,
)

TASK_SOURCES = ("inferred", "none", "oracle")
CONTEXT_PADDINGS = ("mask", "zeros")
TARGET_UPDATES = ("soft", "hard")
COMPUTE_DTYPES = ("float32", "bfloat16")
ACTOR_DISTS = ("tanh_normal", "trunc_normal", "bounded_normal")  # hip_jax.model.action_dist
ACTOR_GRADS = ("dynamics", "reinforce", "both")
RETURN_NORMS = ("none", "percentile")
LATENTS = ("gaussian", "categorical")  # hip_jax.model.categorical
NORMS = ("none", "layer", "rms")  # hip_jax.model.networks
ACTIVATIONS = ("elu", "silu")
SCALAR_DISTS = ("normal", "symexp_twohot")  # hip_jax.model.heads
KL_LOSSES = ("balanced", "split")  # hip_jax.model.kl

__all__ = ["ACTIVATIONS", "ACTOR_DISTS", "ACTOR_GRADS", "BEHAVIORS", "COMPUTE_DTYPES",
           "CONTEXT_PADDINGS", "KL_LOSSES", "LATENTS", "MODELS", "NORMS",
           "RETURN_NORMS", "SCALAR_DISTS", "TARGET_UPDATES", "TASK_SOURCES", "AgentConfig",
           "behavior_fields", "model_fields"]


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

    World-model and critic options of DreamerV3 (Hafner et al. 2023; every default is Dreamer
    v1's; the repository danijar/dreamerv3 at HEAD e3f0224, "ec526b9" its first release, the
    paper's; :mod:`hip_jax.model.heads`, :mod:`hip_jax.model.categorical`,
    :mod:`hip_jax.model.kl` cite the code they follow). HiP's task input ``l`` enters every
    network as before, whatever they are:
      model: the named bundle of these options the config started from (``MODELS``, set as
        ``behavior`` sets ``BEHAVIORS``); ``"dreamerv1"`` is every option off, ``"dreamerv3"``
        all of them on with DreamerV3's values; sizes stay the preset's.
      symlog_obs: the encoder reads ``symlog(o)`` and the decoder regresses ``symlog(o)`` by a
        squared error summed over the dimensions (``rssm.py`` ``Encoder`` ``symlog: True``,
        ``Decoder`` ``symlog_mse``); off: Dreamer v1's unit-variance Gaussian of ``o``.
      reward_dist, value_dist: ``"normal"`` (Dreamer v1: a unit-variance Gaussian, for the
        critic the 0.5 squared error) or ``"symexp_twohot"``: two-hot regression over
        ``twohot_bins`` (odd, DreamerV3 ``configs.yaml`` ``rewhead``/``value`` ``bins: 255``)
        symexp-spaced bins (``embodied/jax/heads.py`` ``Head.symexp_twohot``).
      head_zero_init: the output layers of the reward head and the critic start at zero
        (``configs.yaml`` ``rewhead``/``value`` ``outscale: 0.0``): they predict 0 at first.
      latent: ``"gaussian"`` (Dreamer v1: ``stoch_size`` Gaussians) or ``"categorical"``:
        ``stoch_size`` categoricals of ``latent_classes`` classes, straight-through one-hot
        samples, mixed with ``unimix`` uniform (``configs.yaml`` ``rssm: stoch 32, classes 64,
        unimix 0.01``; ec526b9 ``classes: 32``); the heads read ``stoch_size *
        latent_classes + deter_size`` features.
      norm, activation: every hidden dense layer (encoder, decoder, heads, actor, critic, the
        set encoder, the RSSM cell's layers, the GRU's input layer among them) is followed by
        ``norm`` (``"none"``, ``"layer"`` or ``"rms"``, eps 1e-4: ``nets.py`` ``Norm``) and
        ``activation`` (``"elu"``, Dreamer v1, or ``"silu"``): ``configs.yaml`` ``act: silu,
        norm: rms``; ec526b9 ``act: silu, norm: layer``. The GRU cell itself is unchanged.
      kl_loss: ``"balanced"`` (the paper: ``kl_balance``, free nats on the batch means) or
        ``"split"``: ``kl_dyn_scale * max(free_nats, KL(sg(q) || p)) + kl_rep_scale *
        max(free_nats, KL(q || sg(p)))`` clipped on every step (``rssm.py`` ``RSSM.loss``;
        ec526b9 ``loss_scales: dyn 0.5, rep 0.1``, ``free: 1.0``; HEAD ``dyn: 1.0``); both
        are scaled by ``kl_scale``.
      value_slowreg: weight of the critic's regulariser towards the target critic (an EMA of
        the critic with ``target_update="soft"``): ``-log p_v(sg(v'(s, l)))`` added to the
        value loss with the same weights (``agent.py`` ``imag_loss``: ``value.loss(sg(
        slowvalue.pred()))`` times ``slowreg: 1.0``; ``configs.yaml`` ``slowvalue: {rate:
        0.02, every: 1}``). DreamerV3's replay value loss (``repval``) is not built.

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
    # World-model and critic options (defaults: Dreamer v1; MODELS["dreamerv3"]: DreamerV3).
    model: str = "dreamerv1"
    symlog_obs: bool = False
    reward_dist: str = "normal"
    value_dist: str = "normal"
    twohot_bins: int = 255
    head_zero_init: bool = False
    latent: str = "gaussian"
    latent_classes: int = 32
    unimix: float = 0.01
    norm: str = "none"
    activation: str = "elu"
    kl_loss: str = "balanced"
    kl_dyn_scale: float = 0.5
    kl_rep_scale: float = 0.1
    value_slowreg: float = 0.0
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
        validate(self, _RULES)
        if self.twohot_bins % 2 == 0:
            fail(self, "twohot_bins", "an odd integer >= 3")

    @staticmethod
    def preset(name: str, **overrides: Any) -> AgentConfig:
        """The agent side of a named preset (``PRESETS[name]["agent"]``,
        :mod:`hip_jax.config.bundles`), with optional field overrides."""
        if name not in PRESETS:
            raise ValueError(f"unknown AgentConfig preset {name!r}: allowed {sorted(PRESETS)}")
        fields = {f.name for f in dataclasses.fields(AgentConfig)}
        bad = sorted(set(overrides) - fields)
        if bad:
            raise ValueError(f"unknown AgentConfig field(s) {bad}: allowed {sorted(fields)}")
        sizes = PRESETS[name]["agent"]
        bundles = {k: overrides.get(k, sizes.get(k, "dreamerv1")) for k in ("behavior", "model")}
        return AgentConfig(**{**sizes, **bundle_fields(bundles), **overrides})


# The field table of AgentConfig.__post_init__, checked in this order.
_CHOICES = {
    "task_source": TASK_SOURCES, "context_padding": CONTEXT_PADDINGS,
    "target_update": TARGET_UPDATES, "compute_dtype": COMPUTE_DTYPES,
    "behavior": tuple(BEHAVIORS), "actor_dist": ACTOR_DISTS, "actor_grad": ACTOR_GRADS,
    "return_norm": RETURN_NORMS, "model": tuple(MODELS), "latent": LATENTS, "norm": NORMS,
    "activation": ACTIVATIONS, "reward_dist": SCALAR_DISTS, "value_dist": SCALAR_DISTS,
    "kl_loss": KL_LOSSES,
}
_RULES = (
    *((one_of(allowed), (name,)) for name, allowed in _CHOICES.items()),
    (integer(1), ("latent_task_size", "set_encoder_units", "context_size", "deter_size",
                  "stoch_size", "hidden_size", "encoder_units", "decoder_units", "units",
                  "horizon", "target_period", "batch_size", "seq_len", "unroll")),
    (boolean, ("pcont", "reward_action", "symlog_obs", "head_zero_init")),
    (integer(0), ("encoder_layers", "decoder_layers", "reward_layers", "value_layers",
                  "actor_layers", "pcont_layers")),
    (integer(2), ("latent_classes",)),
    (integer(3, "an odd integer >= 3"), ("twohot_bins",)),
    (POSITIVE, ("task_prior_var", "task_min_var", "min_std", "actor_init_std",
                "actor_mean_scale", "actor_min_std", "model_lr", "actor_lr", "value_lr",
                "grad_clip", "adam_eps")),
    (NON_NEGATIVE, ("free_nats", "kl_scale", "reward_loss_scale", "expl_noise", "pcont_scale",
                    "actor_entropy", "kl_dyn_scale", "kl_rep_scale", "value_slowreg")),
    (FINITE, ("task_prior_mean",)),
    (UNIT_OPEN_LOW, ("task_forgetting", "target_tau", "discount")),
    (UNIT_OPEN_HIGH, ("return_norm_decay", "unimix")),
    (UNIT, ("kl_balance", "lambda_", "actor_grad_mix")),
)
