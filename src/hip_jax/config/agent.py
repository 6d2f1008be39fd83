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

from hip_jax.config.bundles import BEHAVIORS, MODELS, PRESETS, bundle_fields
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
IMAG_CRITICS = ("target", "online")  # hip_jax.model.losses.imagined_returns
IMAG_RETURNS = ("arrival", "next")

__all__ = ["ACTIVATIONS", "ACTOR_DISTS", "ACTOR_GRADS", "BEHAVIORS", "COMPUTE_DTYPES",
           "CONTEXT_PADDINGS", "IMAG_CRITICS", "IMAG_RETURNS", "KL_LOSSES", "LATENTS", "MODELS",
           "NORMS", "RETURN_NORMS", "SCALAR_DISTS", "TARGET_UPDATES", "TASK_SOURCES", "AgentConfig"]


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """Hyperparameters of HiP-Dreamer and its baselines (every field: ``docs/options.md``).

    Defaults are the paper's (Appendix B.3) and Dreamer v1's where the paper is silent. The
    groups, in field order: task inference (``task_source``: ``"inferred"`` HiP-Dreamer,
    ``"none"`` vanilla, ``"oracle"``; sizes of ``l``, the set encoder and the context; padding,
    forgetting, prior), the HiP-RSSM and heads (Dreamer v1 sizes), optimisation, the world-model
    loss (KL balancing, free nats), behaviour (lambda-returns, target critic, exploration), the
    behaviour options of the later Dreamers (``behavior`` and its bundle's fields), DreamerV3's
    world-model and critic options (``model`` and its bundle's fields; HiP's ``l`` enters every
    network whatever they are), termination (``pcont``), data (``batch_size`` x ``seq_len``) and
    speed (``compute_dtype``, ``unroll``: neither changes the algorithm). Bad values raise a
    ``ValueError`` naming the field (the table ``_RULES``).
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
    imag_critic: str = "target"
    imag_returns: str = "arrival"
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
    "kl_loss": KL_LOSSES, "imag_critic": IMAG_CRITICS, "imag_returns": IMAG_RETURNS,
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
