"""hip_jax.model.heads: DreamerV3's symlog / symexp and symexp two-hot regression, against
float64 NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hip_jax.model import heads


def np_symlog(x):
    return np.sign(x) * np.log1p(np.abs(x))


def np_symexp(x):
    return np.sign(x) * np.expm1(np.abs(x))


def np_bins(n):
    half = np_symexp(np.linspace(-20.0, 0.0, (n - 1) // 2 + 1))
    return np.concatenate([half, -half[:-1][::-1]])


def np_twohot(x, bins):
    """The two-hot weights of each target, written independently (float64)."""
    out = np.zeros((len(x), len(bins)))
    for i, v in enumerate(x):
        if v <= bins[0]:
            out[i, 0] = 1.0
        elif v >= bins[-1]:
            out[i, -1] = 1.0
        else:
            k = np.searchsorted(bins, v, side="right") - 1  # bins[k] <= v < bins[k + 1]
            w = (v - bins[k]) / (bins[k + 1] - bins[k])
            out[i, k] += 1.0 - w
            out[i, k + 1] += w
    return out


def np_log_softmax(x):
    x = np.asarray(x, np.float64)
    m = x.max(-1, keepdims=True)
    return x - m - np.log(np.exp(x - m).sum(-1, keepdims=True))


def test_symlog_and_symexp_are_inverse_and_match_numpy():
    x = np.array([-1e6, -123.4, -1.0, -1e-3, 0.0, 1e-3, 0.5, 1.0, 7.0, 1e4, 3e7], np.float32)
    np.testing.assert_allclose(heads.symlog(x), np_symlog(x.astype(np.float64)), rtol=1e-6)
    np.testing.assert_allclose(heads.symexp(heads.symlog(x)), x, rtol=1e-5)
    y = np.linspace(-20.0, 20.0, 101, dtype=np.float32)
    np.testing.assert_allclose(heads.symexp(y), np_symexp(y.astype(np.float64)), rtol=1e-5)
    np.testing.assert_allclose(heads.symlog(heads.symexp(y)), y, rtol=1e-5, atol=1e-6)
    assert float(heads.symlog(0.0)) == 0.0 and float(heads.symexp(0.0)) == 0.0


def test_twohot_bins_are_dreamerv3s_symexp_layout():
    bins = np.asarray(heads.twohot_bins(255))
    ref = np_bins(255)
    assert bins.shape == (255,) and bins.dtype == np.float32
    np.testing.assert_allclose(bins, ref, rtol=1e-5)
    assert bins[127] == 0.0 and np.all(np.diff(bins) > 0)
    np.testing.assert_array_equal(bins, -bins[::-1])  # symmetric about the middle bin
    np.testing.assert_allclose(bins[-1], np.expm1(20.0), rtol=1e-6)
    for bad in (254, 1, 2.0):
        with pytest.raises(ValueError, match="odd integer >= 3"):
            heads.twohot_bins(bad)


def test_twohot_encode_decode_round_trip_against_numpy():
    bins = heads.twohot_bins(255)
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(0, 1, 40), rng.normal(0, 300, 40), [0.0, 1.0, -2.5, 1e5],
                        [float(bins[100]), float(bins[200])]]).astype(np.float32)
    w = np.asarray(heads.twohot_encode(jnp.asarray(x), bins))
    ref = np_twohot(x.astype(np.float64), np.asarray(bins, np.float64))
    np.testing.assert_allclose(w, ref, atol=1e-5)
    np.testing.assert_allclose(w.sum(-1), 1.0, rtol=1e-6)
    assert np.all(w >= 0) and np.all((w > 0).sum(-1) <= 2)
    # the weights' expected value is the target: in float64 exactly, through the head's mean
    np.testing.assert_allclose(w.astype(np.float64) @ np.asarray(bins, np.float64), x,
                               rtol=1e-5, atol=1e-6)
    decoded = heads.twohot_mean(jnp.log(jnp.asarray(w)), bins)
    np.testing.assert_allclose(decoded, x, rtol=1e-5, atol=1e-6)
    # beyond the last bin: all the weight on the end
    far = np.asarray(heads.twohot_encode(jnp.array([1e10, -1e10]), bins))
    assert far[0, -1] == 1.0 and far[1, 0] == 1.0


def test_twohot_expected_value_and_loss_against_numpy():
    bins = heads.twohot_bins(255)
    b64 = np.asarray(bins, np.float64)
    rng = np.random.default_rng(1)
    centre = rng.integers(90, 165, size=(6, 1))
    logits = (-0.5 * ((np.arange(255)[None] - centre) / 6.0) ** 2
              + rng.normal(0, 0.3, (6, 255))).astype(np.float32)
    p = np.exp(np_log_softmax(logits))
    mean = heads.twohot_mean(jnp.asarray(logits), bins)
    np.testing.assert_allclose(mean, p @ b64, rtol=1e-5, atol=1e-5 * (p @ np.abs(b64)).max())
    # uniform probabilities (a zero-initialised head) predict exactly 0
    assert float(heads.twohot_mean(jnp.zeros((255,)), bins)) == 0.0
    target = rng.normal(0, 20, 6).astype(np.float32)
    nll = heads.twohot_nll(jnp.asarray(logits), bins, jnp.asarray(target))
    w = np_twohot(target.astype(np.float64), b64)
    np.testing.assert_allclose(nll, -(w * np_log_softmax(logits)).sum(-1), rtol=1e-5)
    # its gradient is softmax - twohot, and none reaches the target
    g_logits, g_target = jax.grad(lambda lg, t: heads.twohot_nll(lg, bins, t).sum(),
                                  argnums=(0, 1))(jnp.asarray(logits), jnp.asarray(target))
    np.testing.assert_allclose(g_logits, p - w, atol=1e-5)
    np.testing.assert_array_equal(g_target, 0.0)


def test_scalar_head_outputs_dispatch():
    out = jnp.array([[0.5], [-2.0]])
    np.testing.assert_array_equal(heads.scalar_mean("normal", out), [0.5, -2.0])
    np.testing.assert_allclose(heads.scalar_nll("normal", out, jnp.array([1.5, -2.0])),
                               [0.5, 0.0])
    assert heads.scalar_outputs("normal", 255) == 1
    assert heads.scalar_outputs("symexp_twohot", 255) == 255
    logits = jnp.zeros((2, 255))
    np.testing.assert_array_equal(heads.scalar_mean("symexp_twohot", logits), [0.0, 0.0])
    np.testing.assert_allclose(heads.scalar_nll("symexp_twohot", logits, jnp.zeros(2)),
                               np.log(255.0), rtol=1e-6)
