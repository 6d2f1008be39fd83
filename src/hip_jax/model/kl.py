"""The KL term of the ELBO (paper eq. 1) between the posterior q(s_t | ...) and the prior
p(s_t | ...) of the HiP-RSSM, two ways (``AgentConfig.kl_loss``):

- ``"balanced"`` (default; the paper, Appendix B.3): DreamerV2's KL balancing with free nats
  on each batch-mean term (:func:`balanced_kl`), scaled by ``kl_scale``;
- ``"split"``: DreamerV3's dynamics and representation losses (Hafner et al. 2023, Sec. 2,
  eq. 5) with free bits on every step (:func:`split_kl`): ``dyn_scale * max(free, KL(sg(q) ||
  p)) + rep_scale * max(free, KL(q || sg(p)))``, each clipped per step before the mean.
  DreamerV3's reference code: ``dreamerv3/rssm.py`` ``RSSM.loss`` (``dyn =
  _dist(sg(post)).kl(_dist(prior))``, ``rep = _dist(post).kl(_dist(sg(prior)))``, both
  ``jnp.maximum(., free_nats)`` per step), ``configs.yaml`` ``rssm: {free_nats: 1.0}`` and
  ``loss_scales: {dyn: 1.0, rep: 0.1}``; the paper and the first release (commit ec526b9,
  ``configs.yaml`` ``loss_scales: {dyn: 0.5, rep: 0.1}``, ``dyn_loss: {impl: kl, free: 1.0}``,
  ``rep_loss: {impl: kl, free: 1.0}``) use dyn 0.5.

Both take the distributions as pytrees (a :class:`hip_jax.model.networks.Gaussian`, or the
logits of :mod:`hip_jax.model.categorical`) and the KL function of that kind; means run over
the valid rows (``mask`` ``[B, L]``).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from hip_jax.model.networks import gaussian_kl

KLFn = Callable[..., jax.Array]


def masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def _sg(tree):
    return jax.tree_util.tree_map(jax.lax.stop_gradient, tree)


def balanced_kl(post, prior, mask: jax.Array, balance: float, free_nats: float,
                kl_fn: KLFn = gaussian_kl) -> tuple[jax.Array, jax.Array]:
    """DreamerV2 KL balancing with free nats on each batch-mean term.

    ``balance * max(free, E[KL(sg(q) || p)]) + (1 - balance) * max(free, E[KL(q || sg(p))])``:
    the prior is pulled towards the posterior with weight ``balance`` (0.8), the posterior
    towards the prior with ``1 - balance``. Returns ``(loss, E[KL(q || p)])``.
    """
    value = masked_mean(kl_fn(post, prior), mask)
    to_prior = masked_mean(kl_fn(_sg(post), prior), mask)
    to_post = masked_mean(kl_fn(post, _sg(prior)), mask)
    loss = (balance * jnp.maximum(to_prior, free_nats)
            + (1.0 - balance) * jnp.maximum(to_post, free_nats))
    return loss, value


def split_kl(post, prior, mask: jax.Array, dyn_scale: float, rep_scale: float,
             free_nats: float, kl_fn: KLFn = gaussian_kl) -> tuple[jax.Array, jax.Array, dict]:
    """DreamerV3's dynamics and representation losses with free bits on every step.

    ``dyn = max(free, KL(sg(q) || p))`` (trains the prior) and ``rep = max(free, KL(q ||
    sg(p)))`` (trains the posterior), clipped per row ``[B, L]`` and then averaged over the
    valid rows: ``loss = dyn_scale * E[dyn] + rep_scale * E[rep]``. Returns ``(loss, E[KL(q ||
    p)], {"kl_dyn": E[dyn], "kl_rep": E[rep]})``.
    """
    dyn = jnp.maximum(kl_fn(_sg(post), prior), free_nats)
    rep = jnp.maximum(kl_fn(post, _sg(prior)), free_nats)
    value = masked_mean(jax.lax.stop_gradient(kl_fn(post, prior)), mask)
    dyn, rep = masked_mean(dyn, mask), masked_mean(rep, mask)
    return dyn_scale * dyn + rep_scale * rep, value, dict(kl_dyn=dyn, kl_rep=rep)
