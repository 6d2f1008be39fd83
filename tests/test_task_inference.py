"""Task inference: Bayesian aggregation (Appendix B.1), set encoder shape, padding, forgetting."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hip_jax.context import Context
from hip_jax.model.task_inference import (
    SetEncoder,
    TaskInference,
    bayesian_aggregation,
    sample_task,
)


def np_aggregate(x, var, mask, mu0, var0, forgetting=1.0):
    """float64 reference: an explicit loop over the set."""
    x, var, mask = (np.asarray(a, np.float64) for a in (x, var, mask))
    n = x.shape[-2]
    prec = np.full(x.shape[:-2] + x.shape[-1:], 1.0 / var0)
    acc = np.zeros_like(prec)
    for i in range(n):
        w = mask[..., i, None] * forgetting ** (n - 1 - i)
        prec = prec + w / var[..., i, :]
        acc = acc + w * (x[..., i, :] - mu0) / var[..., i, :]
    post_var = 1.0 / prec
    return mu0 + post_var * acc, post_var


@pytest.fixture(scope="module")
def random_set():
    rng = np.random.default_rng(0)
    shape = (3, 4, 7, 5)  # two batch axes, N = 7, D = 5
    x = rng.normal(size=shape) * 2.0
    var = rng.uniform(0.05, 3.0, size=shape)
    mask = (rng.uniform(size=shape[:-1]) < 0.6).astype(np.float64)
    mask[0, 0] = 0.0  # one fully masked set
    return x, var, mask


@pytest.mark.parametrize("forgetting", [1.0, 0.7])
def test_aggregation_matches_float64_reference(random_set, forgetting):
    x, var, mask = random_set
    mu0, var0 = 0.3, 1.7
    mean, v = bayesian_aggregation(jnp.asarray(x, jnp.float32), jnp.asarray(var, jnp.float32),
                                   jnp.asarray(mask, jnp.float32), mu0, var0, forgetting)
    ref_mean, ref_var = np_aggregate(x, var, mask, mu0, var0, forgetting)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(v, ref_var, rtol=1e-5, atol=1e-6)
    assert mean.shape == v.shape == (3, 4, 5)


def test_order_invariance(random_set):
    x, var, mask = random_set
    perm = np.random.default_rng(1).permutation(x.shape[-2])
    a = bayesian_aggregation(jnp.asarray(x), jnp.asarray(var), jnp.asarray(mask))
    b = bayesian_aggregation(jnp.asarray(x[..., perm, :]), jnp.asarray(var[..., perm, :]),
                             jnp.asarray(mask[..., perm]))
    np.testing.assert_allclose(a[0], b[0], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(a[1], b[1], rtol=1e-5, atol=1e-7)


def test_confident_element_dominates_vague_ones():
    n, d = 50, 3
    x = jnp.full((n, d), -2.0).at[17].set(3.0)
    var = jnp.full((n, d), 100.0).at[17].set(1e-4)
    mean, v = bayesian_aggregation(x, var)
    np.testing.assert_allclose(mean, 3.0, atol=1e-2)
    assert np.all(v < 1e-4)
    # Without the confident element the vague ones pull the mean towards -2.
    mean_vague, _ = bayesian_aggregation(x, var, jnp.ones(n).at[17].set(0.0))
    assert np.all(mean_vague < -0.5)


def test_all_masked_gives_prior_even_with_garbage():
    x = jnp.full((2, 6, 4), jnp.nan)
    var = jnp.full((2, 6, 4), -1.0)  # invalid, but masked
    mean, v = bayesian_aggregation(x, var, jnp.zeros((2, 6)), prior_mean=0.5,
                                   prior_variance=2.0)
    np.testing.assert_array_equal(mean, 0.5)
    np.testing.assert_array_equal(v, 2.0)


def test_forgetting_one_equals_plain_and_less_favours_newest(random_set):
    x, var, _ = random_set
    plain = bayesian_aggregation(jnp.asarray(x), jnp.asarray(var))
    one = bayesian_aggregation(jnp.asarray(x), jnp.asarray(var), None, 0.0, 1.0, 1.0)
    np.testing.assert_array_equal(plain[0], one[0])
    np.testing.assert_array_equal(plain[1], one[1])
    # Old evidence says -5, the newest transition says +5, equal variances.
    xs = jnp.concatenate([jnp.full((9, 1), -5.0), jnp.full((1, 1), 5.0)])
    vs = jnp.ones((10, 1))
    m_plain, v_plain = bayesian_aggregation(xs, vs)
    m_forget, v_forget = bayesian_aggregation(xs, vs, forgetting=0.5)
    assert float(m_plain[0]) < -3.0 and float(m_forget[0]) > 0.0
    assert float(v_forget[0]) > float(v_plain[0])  # less total evidence


def test_aggregation_rejects_bad_input():
    x = jnp.zeros((4, 3))
    with pytest.raises(ValueError, match="forgetting=0"):
        bayesian_aggregation(x, jnp.ones((4, 3)), forgetting=0.0)
    with pytest.raises(ValueError, match="forgetting=1.5"):
        bayesian_aggregation(x, jnp.ones((4, 3)), forgetting=1.5)
    with pytest.raises(ValueError, match="mask shape"):
        bayesian_aggregation(x, jnp.ones((4, 3)), jnp.ones((3,)))
    with pytest.raises(ValueError, match="same shape"):
        bayesian_aggregation(x, jnp.ones((4, 2)))


def test_sample_task_is_reparameterised():
    mean, var = jnp.array([1.0, -2.0]), jnp.array([0.25, 4.0])
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    samples = jax.vmap(lambda k: sample_task(k, mean, var))(keys)
    np.testing.assert_allclose(samples.mean(0), mean, atol=0.1)
    np.testing.assert_allclose(samples.var(0), var, rtol=0.1)
    key = jax.random.PRNGKey(1)
    g_mean = jax.grad(lambda m: sample_task(key, m, var).sum())(mean)
    np.testing.assert_allclose(g_mean, 1.0)
    eps = jax.random.normal(key, (2,))
    g_var = jax.grad(lambda v: sample_task(key, mean, v).sum())(var)
    np.testing.assert_allclose(g_var, eps / (2 * jnp.sqrt(var)), rtol=1e-5)


def _context(key, b, n, o=3, a=2):
    ks = jax.random.split(key, 4)
    return Context(jax.random.normal(ks[0], (b, n, o)), jax.random.normal(ks[1], (b, n, a)),
                   jax.random.normal(ks[2], (b, n)), jax.random.normal(ks[3], (b, n, o)),
                   jnp.ones((b, n)))


def test_set_encoder_has_the_paper_shape():
    ctx = _context(jax.random.PRNGKey(0), 2, 5)
    enc = SetEncoder(latent_size=20, units=240)
    params = jax.eval_shape(enc.init, jax.random.PRNGKey(0), ctx)["params"]
    shapes = {k: v["kernel"].shape for k, v in params.items()}
    assert shapes == {"shared": (3 + 2 + 1 + 3, 240), "mean_hidden": (240, 240),
                      "var_hidden": (240, 240), "mean_out": (240, 20), "var_out": (240, 20)}
    real = enc.init(jax.random.PRNGKey(0), ctx)
    mean, var = enc.apply(real, ctx)
    assert mean.shape == var.shape == (2, 5, 20)
    assert np.all(var > 0)


def test_padding_modes():
    """mask: missing transitions contribute nothing; zeros: they are encoded like real ones."""
    n, valid = 6, 2
    ctx = _context(jax.random.PRNGKey(3), 2, n)
    mask = jnp.zeros((2, n)).at[:, n - valid:].set(1.0)
    zero = lambda x: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 2)) > 0, x, 0.0)
    padded = Context(zero(ctx.obs), zero(ctx.action), zero(ctx.reward), zero(ctx.next_obs), mask)
    short = jax.tree_util.tree_map(lambda x: x[:, n - valid:], padded)
    garbage = padded.replace(obs=jnp.where(mask[..., None] > 0, padded.obs, 7.0))

    ti_mask = TaskInference(latent_size=4, units=16, context_padding="mask")
    params = ti_mask.init(jax.random.PRNGKey(0), padded)
    m1, v1 = ti_mask.apply(params, padded)
    m2, v2 = ti_mask.apply(params, short)
    m3, _ = ti_mask.apply(params, garbage)
    np.testing.assert_allclose(m1, m2, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(v1, v2, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(m1, m3, rtol=1e-6, atol=1e-7)

    ti_zero = TaskInference(latent_size=4, units=16, context_padding="zeros")
    mz, vz = ti_zero.apply(params, padded)
    means, variances = SetEncoder(4, 16).apply(
        {"params": params["params"]["set_encoder"]}, padded)
    ref = bayesian_aggregation(means, variances)  # every element counts
    np.testing.assert_allclose(mz, ref[0], rtol=1e-6, atol=1e-7)
    assert np.all(vz < v1)  # the zero transitions add (spurious) precision
