"""The losses of the agent, as pure functions (paper Eq. 1 and Section 3.3; Dreamer v1 Eq. 6-8).

- :func:`world_model_loss`: the negative ELBO of a replay batch (observation and reward
  reconstruction, KL-balanced posterior-prior KL with free nats; :func:`hip_jax.model.rssm.
  model_loss`), with the task input of each sequence chosen by :meth:`Agent.sequence_task`, so
  the set encoder of HiP-Dreamer is trained through it;
- :func:`actor_loss`: ``-mean(cumulative discount * V_lambda)`` of rollouts imagined from the
  posterior states with ``l`` fixed (analytic gradients through the frozen world model);
- :func:`value_loss`: the critic's 0.5 squared error to the same lambda-returns, same weights
  (DreamerV3's options: the two-hot cross-entropy, ``value_dist``, and the regulariser towards
  the target critic's prediction, ``value_slowreg``);
- :func:`evaluate_model`: held-out prediction errors of the world model (no gradient).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from hip_jax.config import AgentConfig
from hip_jax.model import action_dist, behavior, heads
from hip_jax.model.behavior import lambda_returns
from hip_jax.model.networks import Actor, ScalarHead
from hip_jax.model.rssm import Imagined, RSSMState, WorldModel, features, imagine, model_loss

if TYPE_CHECKING:
    from hip_jax.model.agent import Agent
    from hip_jax.model.data import Batch

sg = jax.lax.stop_gradient


def world_model_loss(agent: Agent, wm_params, batch: Batch, key: jax.Array):
    """Negative ELBO of the batch; aux: (posterior states, task input [B, L, T], metrics)."""
    agent.check_batch(batch)
    task_key, obs_key = jax.random.split(key)
    task, stats = agent.sequence_task(wm_params, batch, task_key)
    loss, aux = model_loss(agent.model, wm_params, batch.obs, batch.action, batch.reward,
                           batch.mask, task, obs_key, batch.terminal)
    return loss, (aux.post, task, {**aux.metrics, **stats})


def evaluate_model(agent: Agent, wm_params, batch: Batch, key: jax.Array) -> dict:
    """Held-out prediction errors of the filtered posteriors (``l`` = posterior mean)."""
    task, _ = agent.sequence_task(wm_params, batch, None)
    _, aux = model_loss(agent.model, wm_params, batch.obs, batch.action, batch.reward,
                        batch.mask, task, key, batch.terminal)
    m = aux.metrics
    return dict(reward_mse=m["reward_mse"], obs_loss=m["obs_loss"], kl=m["kl"])


class ActorAux(NamedTuple):
    """What the critic update needs from the actor's rollout (all without gradient), and the
    return-normalisation state after this update."""

    feat: jax.Array  # [T, N, F] the states the returns belong to (T: Rollout.returns)
    task: jax.Array | None  # [T, N, T_l] task input at those steps
    returns: jax.Array  # [T, N]
    weight: jax.Array  # [T, N] cumulative discount times the start's mask, normalised
    metrics: dict
    norm: dict  # AgentState.norm after this update ({} without return normalisation)


class Rollout(NamedTuple):
    """An imagined rollout and its lambda-returns (:func:`imagined_returns`)."""

    traj: Imagined
    feat: jax.Array  # [H, N, F]
    reward: jax.Array  # [H, N]
    value: jax.Array  # [H, N] the critic of cfg.imag_critic at the imagined states
    pcont: jax.Array  # [H, N] discount of each step
    returns: jax.Array  # [T, N]: T = H - 1 ("arrival") or H ("next"), cfg.imag_returns
    weight: jax.Array  # [T, N] stop-gradient cumulative discount times the start's share
    share: jax.Array  # [N] start mask scaled so that its mean is 1
    start_value: jax.Array | None  # [N] the critic at the start ("next" only)


def imagined_returns(actor_params, wm_params, target_params, start: RSSMState,
                     task: jax.Array | None, key: jax.Array, *, cfg: AgentConfig,
                     model: WorldModel, actor: Actor, critic: ScalarHead,
                     start_mask: jax.Array | None = None, delta: jax.Array | None = None,
                     split: jax.Array | None = None) -> Rollout:
    """Imagine ``cfg.horizon`` steps from ``start`` with the actor and compute V_lambda.

    ``target_params``: the critic the returns bootstrap from (``cfg.imag_critic``: the target
    critic, or the online one passed here by :func:`hip_jax.model.update.behavior_step`).
    ``cfg.imag_returns``: ``"arrival"`` (Dreamer v1, DreamerV2 ``lambda_return``): the return
    of imagined state k counts the reward of reaching it, ``R_k = r_k + d_k ((1 - lambda)
    v_{k+1} + lambda R_{k+1})`` for k < H - 1, so it is the return of action k (taken at the
    state before); ``"next"`` (DreamerV3 ``agent.py`` ``lambda_return``, ``rew[:, 1:]``): the
    return of a state counts the rewards after it, one per action taken there, from the start
    on: ``R_k = r_k + d_k ((1 - lambda) v(x_{k+1}) + lambda R_{k+1})`` for k < H with x_0 the
    start, x_{k+1} imagined state k and ``R_H = v(x_H)``, so v(x) excludes the reward of
    reaching x and the action at x_k pairs with ``R_k - v(x_k)``.

    Only ``actor_params`` can receive gradient (through the sampled actions and the frozen
    dynamics). ``delta`` ``[H, N, A]``: added to the actions (:func:`action_gradients`);
    ``split`` (a scalar in [0, 1], diagnostics): the gradient passes through the rewards scaled
    by ``split`` and through the target critic's values by ``1 - split`` (the values are
    unchanged): 1 keeps the reward part of the gradient, 0 the value part.
    """
    wm_params, target_params, start = sg(wm_params), sg(target_params), sg(start)
    task = None if task is None else sg(task)
    kind = cfg.actor_dist

    def policy(feat, tsk, k):
        mean, std = actor.apply(actor_params, feat, tsk)
        return action_dist.sample(kind, k, mean, std)

    traj = imagine(model, wm_params, start, task, policy, key, cfg.horizon, delta)
    feat = features(traj.states)  # [H, N, F]
    reward = model.apply(wm_params, feat, traj.tasks, traj.actions, method=WorldModel.reward)
    value = critic.apply(target_params, feat, traj.tasks)
    if split is not None:
        reward = sg(reward) + split * (reward - sg(reward))
        value = sg(value) + (1.0 - split) * (value - sg(value))
    if cfg.pcont:
        pcont = jax.nn.sigmoid(model.apply(wm_params, feat, traj.tasks,
                                           method=WorldModel.pcont_logits))
    else:
        pcont = jnp.full_like(reward, cfg.discount)
    start_value = None
    if cfg.imag_returns == "next":
        start_value = critic.apply(target_params, features(start), task)
        before = jnp.concatenate([start_value[None], value[:-1]], 0)  # v(x_0..x_{H-1})
        returns = lambda_returns(reward, before, pcont, value[-1], cfg.lambda_, cfg.unroll)
        weight = jnp.cumprod(jnp.concatenate([jnp.ones_like(pcont[:1]), pcont[:-1]], 0), 0)
    else:
        returns = lambda_returns(reward[:-1], value[:-1], pcont[:-1], value[-1], cfg.lambda_,
                                 cfg.unroll)
        weight = jnp.cumprod(jnp.concatenate([jnp.ones_like(pcont[:1]), pcont[:-2]], 0), 0)
    n = returns.shape[1]
    m = jnp.ones((n,), returns.dtype) if start_mask is None else start_mask.astype(returns.dtype)
    # mean over the valid starts and the T steps: sum(w * m * R) / T / sum(m)
    share = m * (n / jnp.maximum(jnp.sum(m), 1.0))  # exactly 1 for all when all are valid
    weight = sg(weight * share[None])
    return Rollout(traj, feat, reward, value, pcont, returns, weight, share, start_value)


def policy_objective(kind: str, grad: str, mix: float, entropy_weight: float,
                     returns: jax.Array, baseline: jax.Array, raw: jax.Array, mean: jax.Array,
                     std: jax.Array, scale) -> tuple[jax.Array, dict]:
    """The per-step objective the actor maximises, ``[T, N]`` (DreamerV2 ``actor_loss``,
    DreamerV3 ``imag_loss``).

    ``returns``: V_lambda of each step (differentiable for ``"dynamics"``/``"both"``);
    ``baseline``: the target critic at the state where the step's action was taken; ``raw``:
    that action's raw sample and ``mean``/``std`` the policy there (differentiable).
    ``"dynamics"``: ``R / scale``; ``"reinforce"``: ``log pi(a) * sg((R - baseline) / scale)``;
    ``"both"``: ``mix`` times the first plus ``1 - mix`` times the second; plus
    ``entropy_weight * H(pi)``.
    """
    metrics = {}
    objective = returns / scale  # exact when scale is 1
    if grad != "dynamics":
        adv = sg((returns - baseline) / scale)
        score = action_dist.log_prob(kind, sg(raw), mean, std) * adv
        objective = score if grad == "reinforce" else mix * objective + (1.0 - mix) * score
        metrics["actor_advantage_abs"] = jnp.mean(jnp.abs(adv))
    if entropy_weight > 0:
        # the sample as a reparameterised function of (mean, std): the pathwise gradient of the
        # tanh-Normal's one-sample entropy estimate (the others have closed forms)
        eps = sg((raw - mean) / std)
        ent = action_dist.entropy(kind, mean, std, mean + std * eps)
        objective = objective + entropy_weight * ent
        metrics["actor_entropy"] = jnp.mean(ent)
    return objective, metrics


def actor_loss(actor_params, wm_params, target_params, start: RSSMState,
               task: jax.Array | None, key: jax.Array, *, cfg: AgentConfig,
               model: WorldModel, actor: Actor, critic: ScalarHead,
               start_mask: jax.Array | None = None, norm: dict | None = None,
               ) -> tuple[jax.Array, ActorAux]:
    """``-mean(cumulative discount * objective)`` over an imagined rollout.

    The objective is V_lambda (Dreamer v1, ``actor_grad="dynamics"``) or the options of
    :func:`policy_objective`, on returns divided by
    :func:`hip_jax.model.behavior.return_scale`.
    World-model and target-critic parameters, the start states and ``l`` are stop-gradient: only
    ``actor_params`` receive gradient (the world model, set encoder included, is frozen during
    behaviour learning). ``start`` and ``task`` are flat ``[N, ...]``. ``start_mask`` ``[N]``
    (default all ones): the mean runs over the starts where it is 1 only, so padded rows of
    short episodes neither start a rollout that counts nor enter the critic's loss. ``norm``:
    ``AgentState.norm`` before this update (default
    :func:`hip_jax.model.behavior.init_norm`).
    """
    # REINFORCE alone needs no gradient through the imagined actions
    imag_params = sg(actor_params) if cfg.actor_grad == "reinforce" else actor_params
    ro = imagined_returns(imag_params, wm_params, target_params, start, task, key, cfg=cfg,
                          model=model, actor=actor, critic=critic, start_mask=start_mask)
    traj, returns, weight, share = ro.traj, ro.returns, ro.weight, ro.share
    norm = behavior.init_norm(cfg) if norm is None else norm
    scale, norm = behavior.return_scale(cfg, norm, returns, share)
    start_feat = sg(features(start))
    t = returns.shape[0]  # one return per action: H - 1 ("arrival") or H ("next")
    extra = {}
    if cfg.actor_grad == "dynamics" and cfg.actor_entropy == 0:
        objective = returns if cfg.return_norm == "none" else returns / scale
    else:
        # the policy where each step's action was taken: the start, then states 0..T-2
        feat_prev = jnp.concatenate([start_feat[None], sg(ro.feat[:t - 1])], 0)
        task_prev = None if traj.tasks is None else sg(traj.tasks[:t])
        mean, std = actor.apply(actor_params, feat_prev, task_prev)
        # the critic there (the REINFORCE baseline): the rollout's values at states 0..T-2
        # are it already, the same parameters and inputs (l is constant along a rollout), so
        # only the start's is computed (-9% of an update's FLOPs), unless the rollout has it
        if ro.start_value is None:
            task_start = None if task is None else sg(task)
            start_value = critic.apply(sg(target_params), start_feat, task_start)
        else:
            start_value = ro.start_value
        baseline = jnp.concatenate([sg(start_value)[None], sg(ro.value[:t - 1])], 0)
        objective, extra = policy_objective(
            cfg.actor_dist, cfg.actor_grad, cfg.actor_grad_mix, cfg.actor_entropy, returns,
            baseline, traj.raw[:t], mean, std, scale)
    loss = -jnp.mean(weight * objective)
    tasks = None if traj.tasks is None else sg(traj.tasks[:t])
    # the states the returns belong to, where the critic learns them
    critic_feat = (sg(ro.feat[:-1]) if cfg.imag_returns == "arrival" else
                   jnp.concatenate([start_feat[None], sg(ro.feat[:-1])], 0))

    def masked(x):  # mean over steps and valid starts
        x = x.reshape(x.shape[:2] + (-1,)).mean(-1)
        return jnp.mean(x * share[None])

    start_mean, start_std = actor.apply(sg(actor_params), start_feat, task)
    action_abs = jnp.abs(traj.actions)
    metrics = dict(
        imag_reward=masked(ro.reward), imag_return=masked(returns),
        imag_action_abs=masked(action_abs), imag_pcont=masked(ro.pcont),
        imag_action_sat=masked((action_abs > 0.99).astype(jnp.float32)),
        actor_std=jnp.mean(jnp.mean(start_std, -1) * share),
        actor_mean_abs=jnp.mean(jnp.mean(jnp.abs(start_mean), -1) * share), **extra)
    if cfg.return_norm != "none":
        metrics["return_scale"] = scale
    return loss, ActorAux(critic_feat, tasks, sg(returns), weight, metrics, norm)


def action_gradients(actor_params, wm_params, target_params, start: RSSMState,
                     task: jax.Array | None, key: jax.Array, *, cfg: AgentConfig,
                     model: WorldModel, actor: Actor, critic: ScalarHead,
                     start_mask: jax.Array | None = None) -> dict:
    """Where the returns push the imagined actions (the saturated-pose diagnostics).

    The gradient of ``J = mean(weight * V_lambda)`` (the analytic actor objective of Dreamer v1,
    whatever ``actor_grad`` is) with respect to each imagined action ``a_t`` (t < H - 1 with
    ``imag_returns="arrival"``, whose last action reaches only the bootstrap), split into the
    part through the rewards (values stop-gradient) and the part through the critic's values
    (rewards stop-gradient):
    ``imag_grad_reward`` and ``imag_grad_value`` (mean |dJ/da| over the actions of valid starts)
    and the outwardness ``sum(g * a) / sum(|g| |a|)`` of each part and of the whole
    (``imag_outward_*``): > 0 pushes the actions towards the bounds, < 0 inwards. All share one
    imagined rollout (one key).
    """
    h, n = cfg.horizon, start.deter.shape[0]
    a_size = actor.action_size
    zero = jnp.zeros((h, n, a_size), jnp.float32)

    def objective(delta, split):
        ro = imagined_returns(actor_params, wm_params, target_params, start, task, key,
                              cfg=cfg, model=model, actor=actor, critic=critic,
                              start_mask=start_mask, delta=delta, split=split)
        return jnp.mean(ro.weight * ro.returns), (ro.traj.actions, ro.share)

    t = h - 1 if cfg.imag_returns == "arrival" else h  # the actions that reach a return

    # both parts in one (vmapped) backward pass: split 1 is the reward part, 0 the value part
    grads, (actions, share) = jax.vmap(jax.grad(objective, has_aux=True), in_axes=(None, 0))(
        zero, jnp.array([1.0, 0.0], jnp.float32))
    g, a = grads[:, :t], sg(actions[0, :t])
    w = (share[0] > 0).astype(jnp.float32)[None, :, None]
    count = jnp.maximum(jnp.sum(w) * t * a_size, 1.0)
    out = {}
    for i, part in enumerate(("reward", "value")):
        out[f"imag_grad_{part}"] = jnp.sum(jnp.abs(g[i]) * w) / count
        out[f"imag_outward_{part}"] = _outward(g[i], a, w)
    out["imag_outward"] = _outward(g[0] + g[1], a, w)
    return out


def _outward(g, a, w):
    return jnp.sum(g * a * w) / jnp.maximum(jnp.sum(jnp.abs(g) * jnp.abs(a) * w), 1e-30)


def value_loss(critic_params, aux: ActorAux, *, critic: ScalarHead,
               cfg: AgentConfig | None = None, target_params=None) -> jax.Array:
    """``mean(cumulative discount * 0.5 * (v(s, l) - sg(V_lambda))^2)``.

    For a two-hot critic (``critic.dist``, ``AgentConfig.value_dist="symexp_twohot"``) the
    two-hot cross-entropy replaces the squared error, and with ``cfg.value_slowreg > 0`` the
    same weights carry ``value_slowreg`` times the loss of the target critic's prediction
    ``sg(v'(s, l))`` (``target_params``, the EMA of the critic), DreamerV3's ``imag_loss``:
    ``weight * (value.loss(sg(ret)) + slowreg * value.loss(sg(slowvalue.pred())))``
    (``dreamerv3/agent.py``).
    """
    slowreg = 0.0 if cfg is None else cfg.value_slowreg
    if critic.dist == "normal" and slowreg == 0:
        value = critic.apply(critic_params, aux.feat, aux.task)
        return jnp.mean(aux.weight * 0.5 * (value - sg(aux.returns)) ** 2)
    out = critic.apply(critic_params, aux.feat, aux.task, method=ScalarHead.raw)
    nll = heads.scalar_nll(critic.dist, out, sg(aux.returns))
    if slowreg > 0:
        if target_params is None:
            raise ValueError("value_loss: target_params=None is invalid with value_slowreg > "
                             "0: allowed the target critic's parameters")
        slow = critic.apply(sg(target_params), aux.feat, aux.task)
        nll = nll + slowreg * heads.scalar_nll(critic.dist, out, sg(slow))
    return jnp.mean(aux.weight * nll)
