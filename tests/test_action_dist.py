"""The actor's action distributions against closed forms (SciPy, float64) and Monte-Carlo
estimates: log-probabilities, entropies, samples, std ranges."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from hip_jax.model import action_dist

MEAN = np.array([[-0.9, -0.3, 0.0, 0.4, 0.95]], np.float32)
STD = np.array([[0.1, 0.5, 1.0, 2.0, 0.3]], np.float32)


def _tanh_normal_entropy(mean, std):
    """H(tanh(U)), U ~ N(mean, std), by quadrature in float64 over u."""
    u = np.linspace(mean - 12 * std, mean + 12 * std, 200_001)
    logn = stats.norm.logpdf(u, mean, std)
    log_py = logn - 2 * (np.log(2) - u - np.logaddexp(0, -2 * u))  # minus log(1 - tanh(u)^2)
    return -np.trapezoid(np.exp(logn) * log_py, u)


def test_tanh_normal_log_prob_and_entropy():
    rng = np.random.default_rng(0)
    mean = np.array([-2.0, 0.0, 0.5, 3.0], np.float32)
    std = np.array([0.3, 1.0, 2.0, 0.7], np.float32)
    u = (mean + std * rng.normal(size=(1000, 4))).astype(np.float32)
    lp = action_dist.log_prob("tanh_normal", jnp.asarray(u[..., None]), mean[:, None],
                              std[:, None])
    y = np.tanh(u.astype(np.float64))
    # change of variables: log N(atanh y) - log(1 - y^2), at moderate |u| where atanh is exact
    ok = np.abs(u) < 4
    ref = stats.norm.logpdf(np.arctanh(y), mean, std) - np.log1p(-y**2)
    np.testing.assert_allclose(np.asarray(lp)[ok], ref[ok], rtol=2e-4, atol=2e-4)
    # stays finite where tanh(u) == 1 in float32
    far = action_dist.log_prob("tanh_normal", jnp.array([[30.0]]), jnp.array([[29.0]]),
                               jnp.array([[1.0]]))
    assert np.isfinite(far).all()
    # the one-sample entropy estimate averages to the entropy (quadrature)
    key = jax.random.key(1)
    m = jnp.broadcast_to(jnp.asarray(mean), (200_000, 4))
    s = jnp.broadcast_to(jnp.asarray(std), (200_000, 4))
    _, raw = action_dist.sample("tanh_normal", key, m, s)
    est = action_dist.entropy("tanh_normal", m[..., None], s[..., None], raw[..., None])
    for i in range(4):
        np.testing.assert_allclose(float(jnp.mean(est[:, i])),
                                   _tanh_normal_entropy(float(mean[i]), float(std[i])),
                                   atol=0.01)


def test_trunc_normal_against_scipy():
    a, b = (-1 - MEAN) / STD, (1 - MEAN) / STD
    x = np.linspace(-0.99, 0.99, 7, dtype=np.float32)[:, None, None] * np.ones_like(MEAN)
    lp = action_dist.log_prob("trunc_normal", jnp.asarray(x[..., None]), MEAN[..., None],
                              STD[..., None])
    ref = stats.truncnorm.logpdf(x, a, b, MEAN, STD)
    np.testing.assert_allclose(np.asarray(lp), ref, rtol=1e-4, atol=1e-4)
    ent = [float(action_dist.entropy("trunc_normal", MEAN[:, i:i + 1], STD[:, i:i + 1])[0])
           for i in range(MEAN.shape[1])]
    np.testing.assert_allclose(ent, stats.truncnorm.entropy(a, b, MEAN, STD)[0], atol=1e-4)
    # samples follow the truncated Normal (Kolmogorov-Smirnov) and stay inside the clip
    n = 20_000
    x, raw = action_dist.sample("trunc_normal", jax.random.key(3),
                                jnp.broadcast_to(MEAN, (n, 5)), jnp.broadcast_to(STD, (n, 5)))
    x = np.asarray(x)
    np.testing.assert_array_equal(x, np.asarray(raw))
    assert np.all(np.abs(x) <= 1 - 1e-6)
    for i in range(5):
        cdf = lambda v, i=i: stats.truncnorm.cdf(v, a[0, i], b[0, i], MEAN[0, i], STD[0, i])
        assert stats.kstest(x[:, i], cdf).pvalue > 1e-3, i


def test_bounded_normal_against_scipy_and_clipping():
    raw = np.array([[-1.7, -0.2, 0.3, 1.2, 0.9]], np.float32)
    lp = action_dist.log_prob("bounded_normal", jnp.asarray(raw), MEAN, STD)
    np.testing.assert_allclose(float(lp[0]), stats.norm.logpdf(raw, MEAN, STD).sum(),
                               rtol=1e-5)
    ent = action_dist.entropy("bounded_normal", MEAN, STD)
    np.testing.assert_allclose(float(ent[0]), stats.norm.entropy(MEAN, STD).sum(), rtol=1e-5)
    action, r = action_dist.sample("bounded_normal", jax.random.key(0),
                                   jnp.broadcast_to(MEAN, (5000, 5)),
                                   jnp.broadcast_to(STD, (5000, 5)))
    np.testing.assert_array_equal(action, np.clip(r, -1, 1))
    assert float(jnp.max(jnp.abs(r))) > 1.0  # the raw sample is unbounded
    np.testing.assert_allclose(np.mean(np.asarray(r), 0), MEAN[0], atol=0.06)
    np.testing.assert_allclose(np.std(np.asarray(r), 0), STD[0], rtol=0.05)


@pytest.mark.parametrize("kind,low,high", [("trunc_normal", 0.1, 2.1),
                                           ("bounded_normal", 0.1, 1.0)])
def test_std_ranges_and_means_of_the_bounded_distributions(kind, low, high):
    y = jnp.array([-1e3, -5.0, 0.0, 5.0, 1e3])
    mean, std = action_dist.parameters(kind, 3 * y, y)
    assert float(std.min()) >= low - 1e-6 and float(std.max()) <= high + 1e-6
    np.testing.assert_allclose(np.asarray(std)[[0, -1]], [low, high], rtol=1e-5)
    assert float(jnp.max(jnp.abs(mean))) <= 1.0
    np.testing.assert_array_equal(action_dist.mode(kind, mean), mean)


def test_tanh_normal_parameters_are_dreamer_v1s():
    x, y = jnp.array([0.0, 10.0, -30.0]), jnp.array([0.0, -3.0, 4.0])
    mean, std = action_dist.parameters("tanh_normal", x, y, init_std=5.0, mean_scale=5.0,
                                       min_std=1e-4)
    np.testing.assert_allclose(mean, 5 * np.tanh(np.asarray(x) / 5), rtol=1e-6)
    np.testing.assert_allclose(std[0], 5.0 + 1e-4, rtol=1e-6)
    np.testing.assert_allclose(action_dist.mode("tanh_normal", mean), np.tanh(mean), rtol=1e-6)
    with pytest.raises(ValueError, match="allowed one of"):
        action_dist.parameters("gamma", x, y)
