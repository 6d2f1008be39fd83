"""hip_jax.model.networks: the Gaussian and tanh-Normal formulas against float64 closed forms,
the LAPACK-free orthogonal initialiser, global-norm clipping against optax, the actor head."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from conftest import np_kl

from hip_jax.model.networks import (
    Actor,
    Gaussian,
    clip_by_global_norm,
    gaussian_entropy,
    gaussian_kl,
    gaussian_log_prob,
    global_norm,
    orthogonal,
)

A = 2  # action size of the actor head
leaves = jax.tree_util.tree_leaves


def test_gaussian_formulas_against_float64():
    rng = np.random.default_rng(0)
    m1, m2, x = (rng.normal(size=(5, 7)) for _ in range(3))
    s1, s2 = (rng.uniform(0.1, 2.0, size=(5, 7)) for _ in range(2))
    f = lambda a: jnp.asarray(a, jnp.float32)
    np.testing.assert_allclose(gaussian_kl(Gaussian(f(m1), f(s1)), Gaussian(f(m2), f(s2))),
                               np_kl(m1, s1, m2, s2), rtol=1e-5, atol=1e-5)
    ref_lp = np.sum(-0.5 * ((x - m1) / s1) ** 2 - np.log(s1) - 0.5 * np.log(2 * np.pi), -1)
    np.testing.assert_allclose(gaussian_log_prob(f(x), Gaussian(f(m1), f(s1))), ref_lp,
                               rtol=1e-5, atol=1e-5)
    ref_h = np.sum(0.5 * np.log(2 * np.pi * np.e * s1**2), -1)
    np.testing.assert_allclose(gaussian_entropy(Gaussian(f(m1), f(s1))), ref_h, rtol=1e-5)


@pytest.mark.parametrize("shape", [(8, 8), (6, 3), (3, 6), (2, 3, 4)])
def test_orthogonal_init_equals_householder_qr(shape):
    """The LAPACK-free initialiser is jax's orthogonal initialiser: same draw, same matrix."""
    key = jax.random.PRNGKey(3)
    got = np.asarray(orthogonal(2.0)(key, shape), np.float64)
    n_cols = shape[-1]
    n_rows = int(np.prod(shape)) // n_cols
    z = np.asarray(jax.random.normal(key, (max(n_rows, n_cols), min(n_rows, n_cols))), np.float64)
    q, r = np.linalg.qr(z)
    q = q * np.sign(np.diag(r))
    want = 2.0 * (q.T if n_rows < n_cols else q).reshape(shape)
    np.testing.assert_allclose(got, want, atol=2e-5)
    np.testing.assert_allclose(np.asarray(jax.nn.initializers.orthogonal(2.0)(key, shape)), want,
                               atol=2e-5)
    flat = got.reshape(n_rows, n_cols) / 2.0
    gram = flat.T @ flat if n_rows >= n_cols else flat @ flat.T
    np.testing.assert_allclose(gram, np.eye(min(n_rows, n_cols)), atol=1e-5)


def test_global_norm_clipping_equals_optax():
    ks = jax.random.split(jax.random.PRNGKey(0), 4)
    tree = {"a": jax.random.normal(ks[0], (7, 5)), "b": {"c": jax.random.normal(ks[1], (1,)),
            "d": jax.random.normal(ks[2], ())}, "e": jax.random.normal(ks[3], (3, 2, 4))}
    norm = float(optax.tree.norm(tree))
    np.testing.assert_allclose(global_norm(tree), norm, rtol=1e-6)

    @jax.jit
    def both(t, max_norm):
        ours = clip_by_global_norm(max_norm).update(t, optax.EmptyState())[0]
        ref = optax.clip_by_global_norm(max_norm).update(t, optax.EmptyState())[0]
        return ours, ref

    for max_norm in (norm / 3, norm * 2):
        ours, ref = both(tree, max_norm)
        for x, y in zip(leaves(ours), leaves(ref), strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)
    assert abs(float(global_norm(both(tree, norm / 3)[0])) - norm / 3) < 1e-4 * norm


def test_actor_head_is_a_scaled_tanh_normal():
    actor = Actor(A, layers=2, units=8, init_std=5.0, mean_scale=5.0, min_std=1e-4)
    feat = jax.random.normal(jax.random.PRNGKey(0), (6, 4))
    params = actor.init(jax.random.PRNGKey(1), feat, None)
    mean, std = actor.apply(params, feat, None)
    assert mean.shape == std.shape == (6, A)
    assert np.all(np.abs(mean) < 5.0) and np.all(std > 1e-4)
    # With the output layer zeroed: mean 0 and std = init_std + min_std exactly.
    zeroed = jax.tree_util.tree_map(jnp.zeros_like, params["params"]["MLP_0"]["Dense_2"])
    p = {"params": {"MLP_0": {**params["params"]["MLP_0"], "Dense_2": zeroed}}}
    mean0, std0 = actor.apply(p, feat, None)
    np.testing.assert_allclose(mean0, 0.0, atol=1e-7)
    np.testing.assert_allclose(std0, 5.0 + 1e-4, rtol=1e-6)
