"""hip_jax.model.kl: DreamerV3's dynamics / representation split with free bits on every step,
against a hand computation; which side each term trains."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
from conftest import np_kl

from hip_jax.model import categorical as cat
from hip_jax.model.kl import balanced_kl, split_kl
from hip_jax.model.networks import Gaussian

B, L, D = 2, 3, 4


def _gaussians():
    ks = jax.random.split(jax.random.PRNGKey(0), 4)
    pm = jax.random.normal(ks[0], (B, L, D))
    qm = pm + jnp.linspace(0.05, 1.5, B * L).reshape(B, L, 1) * jax.random.normal(ks[1], (B, L, D))
    ps = 0.5 + jax.nn.softplus(jax.random.normal(ks[2], (B, L, D)))
    qs = ps * jnp.exp(0.1 * jax.random.normal(ks[3], (B, L, D)))
    return pm, ps, qm, qs


def test_split_kl_with_free_bits_against_a_hand_computation():
    pm, ps, qm, qs = _gaussians()
    mask = jnp.ones((B, L)).at[1, 2].set(0.0)
    free, dyn_s, rep_s = 1.0, 0.5, 0.1
    loss, value, parts = split_kl(Gaussian(pm, ps), Gaussian(qm, qs), mask, dyn_s, rep_s, free)
    kl = np_kl(pm, ps, qm, qs)  # [B, L]
    m = np.asarray(mask, np.float64)
    assert 0 < (kl < free).sum() < kl.size  # some steps under the free bits, some over
    clipped = (np.maximum(kl, free) * m).sum() / m.sum()  # free bits on every step, then mean
    np.testing.assert_allclose(parts["kl_dyn"], clipped, rtol=1e-5)
    np.testing.assert_allclose(parts["kl_rep"], clipped, rtol=1e-5)
    np.testing.assert_allclose(loss, (dyn_s + rep_s) * clipped, rtol=1e-5)
    np.testing.assert_allclose(value, (kl * m).sum() / m.sum(), rtol=1e-5)
    # not the balanced loss's clip of the batch mean
    balanced, _ = balanced_kl(Gaussian(pm, ps), Gaussian(qm, qs), mask, 0.5, free)
    assert not np.isclose(float(balanced), clipped)


def test_split_kl_trains_prior_by_dyn_and_posterior_by_rep_above_the_free_bits():
    pm, ps, qm, qs = _gaussians()
    mask = jnp.ones((B, L))
    kl = np_kl(pm, ps, qm, qs)

    def loss(post_mean, prior_mean, dyn_s, rep_s):
        return split_kl(Gaussian(post_mean, ps), Gaussian(prior_mean, qs), mask, dyn_s, rep_s,
                        1.0)[0]

    g = jax.grad(loss, argnums=(0, 1))
    g_post, g_prior = g(pm, qm, 1.0, 0.0)  # dyn only
    np.testing.assert_array_equal(g_post, 0.0)
    assert float(jnp.abs(g_prior).max()) > 0
    g_post, g_prior = g(pm, qm, 0.0, 1.0)  # rep only
    np.testing.assert_array_equal(g_prior, 0.0)
    # steps under the free bits get no gradient; the others the KL's own
    under = kl < 1.0
    np.testing.assert_array_equal(np.asarray(g_post)[under], 0.0)
    # d KL(q || p) / d mean_q = (mean_q - mean_p) / std_p^2, over the B * L steps of the mean
    g_kl = np.asarray((pm - qm) / qs**2, np.float64) / (B * L)
    np.testing.assert_allclose(np.asarray(g_post)[~under], g_kl[~under], rtol=1e-4, atol=1e-7)


def test_split_kl_of_categorical_latents():
    classes, groups = 4, 3
    p = 2.0 * jax.random.normal(jax.random.PRNGKey(1), (B, L, groups * classes))
    q = jax.random.normal(jax.random.PRNGKey(2), (B, L, groups * classes))
    kl_fn = functools.partial(cat.categorical_kl, classes=classes)
    mask = jnp.ones((B, L))
    loss, value, parts = split_kl(p, q, mask, 0.5, 0.1, 1.0, kl_fn)
    kl = np.asarray(cat.categorical_kl(p, q, classes), np.float64)
    np.testing.assert_allclose(value, kl.mean(), rtol=1e-5)
    np.testing.assert_allclose(loss, 0.6 * np.maximum(kl, 1.0).mean(), rtol=1e-5)
