"""The HiP-RSSM world model (paper section 3.2, figure 2), built on Dreamer v1's RSSM.

Described in full in ``docs/design.md`` ("The HiP-RSSM").
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from hip_jax.config import AgentConfig
from hip_jax.context import Context
from hip_jax.model import categorical, heads
from hip_jax.model.categorical import CategoricalState
from hip_jax.model.kl import balanced_kl, masked_mean, split_kl
from hip_jax.model.networks import (
    ACTIVATION_FNS,
    MLP,
    Gaussian,
    ScalarHead,
    compute_dtype,
    concat_task,
    dense,
    gaussian_kl,
    gaussian_sample,
    norm_layer,
    orthogonal,
    to_float32,
    unit_gaussian_log_prob,
)
from hip_jax.model.task_inference import TaskInference


@struct.dataclass
class RSSMState:
    """Mean and std of the stochastic state's distribution, its sample, and the GRU state."""

    mean: jax.Array
    std: jax.Array
    stoch: jax.Array
    deter: jax.Array

    @property
    def dist(self) -> Gaussian:
        return Gaussian(self.mean, self.std)


def features(state: RSSMState | CategoricalState) -> jax.Array:
    """The model state as the heads see it: ``concat(z_t, h_t)``."""
    return jnp.concatenate([state.stoch, state.deter], -1)


def feature_size(cfg: AgentConfig) -> int:
    """Width of :func:`features`: ``stoch_size`` (times ``latent_classes`` for categorical
    latents) plus ``deter_size``."""
    classes = cfg.latent_classes if cfg.latent == "categorical" else 1
    return cfg.stoch_size * classes + cfg.deter_size


def zero_state(batch_shape: tuple[int, ...], cfg: AgentConfig) -> RSSMState | CategoricalState:
    """The initial state of a sequence (all zeros, std zero too as in Dreamer v1)."""
    if cfg.latent == "categorical":
        return categorical.zero_state(batch_shape, cfg.stoch_size, cfg.latent_classes,
                                      cfg.deter_size)
    z = jnp.zeros(batch_shape + (cfg.stoch_size,), jnp.float32)
    return RSSMState(z, z, z, jnp.zeros(batch_shape + (cfg.deter_size,), jnp.float32))


def latent_kl(cfg: AgentConfig) -> Callable[..., jax.Array]:
    """``KL(p || q)`` of two states' ``dist`` (:func:`hip_jax.model.networks.gaussian_kl`, or
    :func:`hip_jax.model.categorical.categorical_kl` of their logits)."""
    if cfg.latent == "categorical":
        return functools.partial(categorical.categorical_kl, classes=cfg.latent_classes)
    return gaussian_kl


def _gaussian(x: jax.Array, min_std: float) -> Gaussian:
    mean, std = jnp.split(x, 2, -1)
    return Gaussian(mean, jax.nn.softplus(std) + min_std)


class WorldModel(nn.Module):
    """Observation encoder, HiP-RSSM cell, observation decoder, reward model, set encoder.

    ``obs_size`` is the observation size; the task input width follows from the inputs (it is
    ``cfg.latent_task_size`` for ``inferred``, the env's task size for ``oracle``; ``none`` passes
    no task and the kernels have no task rows).
    """

    cfg: AgentConfig
    obs_size: int

    @property
    def dtype(self):
        """The dense layers' compute dtype (``None``: float32, flax's default)."""
        return compute_dtype(self.cfg.compute_dtype)

    def setup(self):
        c = self.cfg
        dt = self.dtype
        na = dict(norm=c.norm, act=c.activation)
        self.encoder = MLP(c.encoder_layers, c.encoder_units, dtype=dt, **na)
        self.decoder = MLP(c.decoder_layers, c.decoder_units, self.obs_size, dt, **na)
        self.reward_head = ScalarHead(c.reward_layers, c.units, dt, dist=c.reward_dist,
                                      bins=c.twohot_bins, zero_init=c.head_zero_init, **na)
        if c.pcont:
            self.pcont_head = ScalarHead(c.pcont_layers, c.units, dt, **na)
        self.img_in = dense(c.hidden_size, dt)
        if dt is None:
            self.gru = nn.GRUCell(c.deter_size, recurrent_kernel_init=orthogonal())
        else:
            self.gru = nn.GRUCell(c.deter_size, recurrent_kernel_init=orthogonal(), dtype=dt,
                                  param_dtype=jnp.float32)
        self.img_out = dense(c.hidden_size, dt)
        width = c.stoch_size * c.latent_classes if c.latent == "categorical" else 2 * c.stoch_size
        self.img_dist = dense(width, dt)
        self.obs_out = dense(c.hidden_size, dt)
        self.obs_dist = dense(width, dt)
        if c.norm != "none":  # DreamerV3: Linear, Norm, act in every layer of the cell
            self.img_in_norm, self.img_out_norm, self.obs_out_norm = (
                norm_layer(c.norm, dt) for _ in range(3))
        if c.task_source == "inferred":
            self.task_inference = TaskInference(
                c.latent_task_size, c.set_encoder_units, c.task_min_var, c.context_padding,
                c.task_forgetting, c.task_prior_mean, c.task_prior_var, dt, c.norm,
                c.activation)

    def _act(self, x: jax.Array, norm: str) -> jax.Array:
        """``elu(x)`` (Dreamer v1), or ``activation(norm(x))`` with the cell's norm layer."""
        if self.cfg.norm != "none":
            x = getattr(self, norm)(x)
        return ACTIVATION_FNS[self.cfg.activation](x)

    def _stoch_state(self, raw: jax.Array, deter: jax.Array,
                     key: jax.Array) -> RSSMState | CategoricalState:
        """The stochastic state of a distribution layer's output ``raw`` (float32)."""
        c = self.cfg
        if c.latent == "categorical":
            logits = categorical.unimix_logits(raw, c.latent_classes, c.unimix)
            return CategoricalState(logits, categorical.sample(key, logits, c.latent_classes),
                                    deter)
        dist = _gaussian(raw, c.min_std)
        return RSSMState(dist.mean, dist.std, gaussian_sample(key, dist), deter)

    def embed(self, obs: jax.Array) -> jax.Array:
        """The encoder's features of ``o`` (of ``symlog(o)`` with ``symlog_obs``)."""
        return self.encoder(heads.symlog(obs) if self.cfg.symlog_obs else obs)

    def img_step(self, prev: RSSMState, prev_action: jax.Array, task: jax.Array | None,
                 key: jax.Array) -> RSSMState:
        """Prior p(s_t | s_{t-1}, a_{t-1}, l): one imagined step."""
        x = jnp.concatenate([prev.stoch, prev_action], -1)
        x = self._act(self.img_in(concat_task(x, task)), "img_in_norm")
        deter, _ = self.gru(prev.deter, x)
        deter = to_float32(deter, self.dtype)
        y = self._act(self.img_out(concat_task(deter, task)), "img_out_norm")
        return self._stoch_state(to_float32(self.img_dist(y), self.dtype), deter, key)

    def obs_step(self, prev: RSSMState, prev_action: jax.Array, embed: jax.Array,
                 task: jax.Array | None, key: jax.Array) -> tuple[RSSMState, RSSMState]:
        """Posterior q(s_t | s_{t-1}, a_{t-1}, o_t, l) and the prior of the same step."""
        prior_key, post_key = jax.random.split(key)
        prior = self.img_step(prev, prev_action, task, prior_key)
        x = jnp.concatenate([prior.deter, embed], -1)
        y = self._act(self.obs_out(concat_task(x, task)), "obs_out_norm")
        post = self._stoch_state(to_float32(self.obs_dist(y), self.dtype), prior.deter, post_key)
        return post, prior

    def decode(self, feat: jax.Array, task: jax.Array | None) -> jax.Array:
        """Mean of p(o_t | s_t, l) (unit variance); of ``symlog(o_t)`` with ``symlog_obs``."""
        return self.decoder(concat_task(feat, task))

    def reward_out(self, feat: jax.Array, task: jax.Array | None,
                   action: jax.Array | None = None) -> jax.Array:
        """The reward head's output layer (:meth:`ScalarHead.raw`; see :meth:`reward`)."""
        if self.cfg.reward_action:
            if action is None:
                raise ValueError("WorldModel.reward: action=None is invalid with "
                                 "reward_action=True: allowed the actions that led to feat")
            feat = jnp.concatenate([feat, action.astype(feat.dtype)], -1)
        return self.reward_head.raw(feat, task)

    def reward(self, feat: jax.Array, task: jax.Array | None,
               action: jax.Array | None = None) -> jax.Array:
        """Mean of p(r_t | s_t, l) (unit variance, or the two-hot's expected value); with
        ``reward_action`` p(r_t | s_t, a_{t-1}, l), ``action`` being the action that led to
        ``s_t`` (required then, ignored else)."""
        return heads.scalar_mean(self.cfg.reward_dist, self.reward_out(feat, task, action))

    def pcont_logits(self, feat: jax.Array, task: jax.Array | None) -> jax.Array:
        """Logits of the Bernoulli p(gamma_t | s_t, l); only with ``pcont=True``."""
        return self.pcont_head(feat, task)

    def infer_task(self, context: Context) -> tuple[jax.Array, jax.Array]:
        """(mean, variance) of p(l | C); only for ``task_source="inferred"``."""
        return self.task_inference(context)

    def init_all(self, obs, action, task, context):
        """Touch every submodule once (used by ``init``); shapes ``[B, ...]``."""
        key = jax.random.PRNGKey(0)
        state = zero_state(obs.shape[:1], self.cfg)
        post, _ = self.obs_step(state, action, self.embed(obs), task, key)
        feat = features(post)
        out = (self.decode(feat, task), self.reward(feat, task, action))
        if self.cfg.pcont:
            out = out + (self.pcont_logits(feat, task),)
        if self.cfg.task_source == "inferred":
            out = out + self.infer_task(context)
        return out


def observe(model: WorldModel, params, obs: jax.Array, action: jax.Array,
            task: jax.Array | None, key: jax.Array,
            start: RSSMState | None = None) -> tuple[RSSMState, RSSMState]:
    """Filter a batch of sequences: posteriors and priors ``[B, L, ...]``.

    Args:
      obs: ``[B, L, O]``; action: ``[B, L, A]`` (``action[:, t]`` precedes ``obs[:, t]``).
      task: ``[B, L, T]`` (the ``l`` in force at each step; constant over L for ``inferred``)
        or ``None``.
      start: the state before the first step (default: zeros).
    """
    b, length = obs.shape[:2]
    embed = model.apply(params, obs, method=WorldModel.embed)
    state = zero_state((b,), model.cfg) if start is None else start
    keys = jax.random.split(key, length)
    swap = lambda x: jnp.swapaxes(x, 0, 1)
    xs = (swap(embed), swap(action), None if task is None else swap(task), keys)

    def step(prev, x):
        emb, act, tsk, k = x
        post, prior = model.apply(params, prev, act, emb, tsk, k, method=WorldModel.obs_step)
        return post, (post, prior)

    _, (post, prior) = jax.lax.scan(step, state, xs, unroll=model.cfg.unroll)
    return jax.tree_util.tree_map(swap, post), jax.tree_util.tree_map(swap, prior)


class Imagined(NamedTuple):
    """An imagined rollout, time-major ``[H, N, ...]``: the H states after the start, the actions
    that led to them, the policy's raw samples of those actions (what their log-probability is
    computed from, :mod:`hip_jax.model.action_dist`), and the task input used at each step
    (``None`` for ``none``)."""

    states: RSSMState
    actions: jax.Array
    tasks: jax.Array | None
    raw: jax.Array


PolicyFn = Callable[[jax.Array, jax.Array | None, jax.Array], tuple[jax.Array, jax.Array]]


def imagine(model: WorldModel, params, start: RSSMState, task: jax.Array | None,
            policy: PolicyFn, key: jax.Array, horizon: int,
            delta: jax.Array | None = None) -> Imagined:
    """Roll the prior forward ``horizon`` steps from ``start`` ``[N, ...]`` with ``l`` fixed.

    ``policy(feat, task, key) -> (action, raw)`` (Dreamer v1 feeds it stop-gradient features;
    the gradient reaches the actor through the actions and the dynamics). ``delta``
    ``[H, N, A]`` (diagnostics): added to the actions, so that the gradient with respect to it
    is the gradient with respect to the imagined actions.
    """
    keys = jax.random.split(key, horizon)

    def step(carry, x):
        state, tsk = carry
        k, d = x
        act_key, img_key = jax.random.split(k)
        action, raw = policy(jax.lax.stop_gradient(features(state)), tsk, act_key)
        if d is not None:
            action = action + d
        nxt = model.apply(params, state, action, tsk, img_key, method=WorldModel.img_step)
        return (nxt, tsk), (nxt, action, tsk, raw)

    _, (states, actions, tasks, raw) = jax.lax.scan(step, (start, task), (keys, delta),
                                                    unroll=model.cfg.unroll)
    return Imagined(states, actions, tasks, raw)


class ModelLossAux(NamedTuple):
    post: RSSMState
    metrics: dict


def pcont_nll(logits: jax.Array, target: jax.Array) -> jax.Array:
    """``-log p(target)`` of a Bernoulli with ``logits`` for a target in [0, 1] (cross-entropy,
    as Dreamer v1's ``Bernoulli.log_prob`` of the soft target ``discount * (1 - terminal)``)."""
    return jax.nn.softplus(logits) - target * logits


def model_loss(model: WorldModel, params, obs: jax.Array, action: jax.Array,
               reward: jax.Array, mask: jax.Array, task: jax.Array | None,
               key: jax.Array, terminal: jax.Array | None = None,
               ) -> tuple[jax.Array, ModelLossAux]:
    """Negative ELBO of eq. (1): observation and reward NLL plus the balanced KL.

    Unit-variance Gaussian log-likelihoods summed over observation dimensions; means over the
    valid rows (``mask`` ``[B, L]``). Total: ``obs_nll + reward_loss_scale * reward_nll +
    kl_scale * kl_loss``, plus ``pcont_scale * pcont_nll`` with ``pcont=True`` (``terminal``
    ``[B, L]`` is then required: the target of row t is ``discount * (1 - terminal[t])``).
    DreamerV3's options: ``symlog_obs`` makes ``obs_nll`` the squared error to ``symlog(o)``
    summed over the dimensions (``symlog_mse``), ``reward_dist="symexp_twohot"`` the reward
    term the two-hot cross-entropy, ``kl_loss="split"`` the KL term :func:`split_kl`.
    """
    cfg = model.cfg
    if cfg.pcont and terminal is None:
        raise ValueError("model_loss: terminal=None is invalid with pcont=True: allowed the "
                         "batch's terminal flags [B, L]")
    post, prior = observe(model, params, obs, action, task, key)
    feat = features(post)
    obs_pred = model.apply(params, feat, task, method=WorldModel.decode)
    if cfg.symlog_obs:
        err = (obs_pred - jax.lax.stop_gradient(heads.symlog(obs))) ** 2
        obs_nll = masked_mean(jnp.sum(err, -1), mask)
    else:
        obs_nll = -masked_mean(unit_gaussian_log_prob(obs, obs_pred), mask)
    if cfg.reward_dist == "normal":
        reward_pred = model.apply(params, feat, task, action, method=WorldModel.reward)
        reward_nll = -masked_mean(unit_gaussian_log_prob(reward, reward_pred, 0), mask)
    else:
        out = model.apply(params, feat, task, action, method=WorldModel.reward_out)
        reward_pred = heads.scalar_mean(cfg.reward_dist, out)
        reward_nll = masked_mean(heads.scalar_nll(cfg.reward_dist, out, reward), mask)
    kl_fn, extra = latent_kl(cfg), {}
    if cfg.kl_loss == "split":
        kl_loss, kl, extra = split_kl(post.dist, prior.dist, mask, cfg.kl_dyn_scale,
                                      cfg.kl_rep_scale, cfg.free_nats, kl_fn)
    else:
        kl_loss, kl = balanced_kl(post.dist, prior.dist, mask, cfg.kl_balance, cfg.free_nats,
                                  kl_fn)
    loss = obs_nll + cfg.reward_loss_scale * reward_nll + cfg.kl_scale * kl_loss
    metrics = dict(
        obs_loss=obs_nll, reward_loss=reward_nll, kl=kl, kl_loss=kl_loss,
        reward_mse=masked_mean((reward_pred - reward) ** 2, mask), **extra)
    if cfg.latent == "categorical":  # DreamerV3's dyn_ent and rep_ent
        ent = lambda st: masked_mean(categorical.categorical_entropy(st.logits,
                                                                     cfg.latent_classes), mask)
        metrics.update(prior_ent=ent(prior), post_ent=ent(post))
    else:
        metrics.update(prior_std=masked_mean(jnp.mean(prior.std, -1), mask),
                       post_std=masked_mean(jnp.mean(post.std, -1), mask))
    if cfg.pcont:
        logits = model.apply(params, feat, task, method=WorldModel.pcont_logits)
        target = cfg.discount * (1.0 - terminal)
        nll = masked_mean(pcont_nll(logits, target), mask)
        loss = loss + cfg.pcont_scale * nll
        metrics.update(pcont_loss=nll,
                       pcont_error=masked_mean(jnp.abs(jax.nn.sigmoid(logits) - target), mask))
    metrics["model_loss"] = loss
    return loss, ModelLossAux(post, metrics)
