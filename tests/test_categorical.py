"""hip_jax.model.categorical: DreamerV3's discrete latents (unimix, straight-through samples,
KL and entropy) against float64 NumPy closed forms."""

import jax
import jax.numpy as jnp
import numpy as np

from hip_jax.model import categorical as cat

S, K = 3, 5  # groups, classes


def np_log_softmax(x):
    x = np.asarray(x, np.float64)
    m = x.max(-1, keepdims=True)
    return x - m - np.log(np.exp(x - m).sum(-1, keepdims=True))


def groups(x):
    return np.asarray(x, np.float64).reshape(x.shape[:-1] + (S, K))


def test_unimix_mixes_one_percent_uniform():
    raw = 4.0 * jax.random.normal(jax.random.PRNGKey(0), (4, S * K))
    probs = np.exp(groups(cat.unimix_logits(raw, K, 0.01)))
    ref = 0.99 * np.exp(np_log_softmax(groups(raw))) + 0.01 / K
    np.testing.assert_allclose(probs, ref, rtol=1e-5)
    np.testing.assert_allclose(probs.sum(-1), 1.0, rtol=1e-6)
    assert probs.min() >= 0.01 / K * (1 - 1e-6)
    np.testing.assert_allclose(groups(cat.unimix_logits(raw, K, 0.0)), np_log_softmax(groups(raw)),
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(cat.probs(cat.unimix_logits(raw, K, 0.01), K).reshape(4, S, K), ref,
                               rtol=1e-5)


def test_sample_is_one_hot_with_the_gradient_of_the_probabilities():
    logits = cat.unimix_logits(jax.random.normal(jax.random.PRNGKey(1), (2, S * K)), K, 0.01)
    key = jax.random.PRNGKey(2)
    z = np.asarray(cat.sample(key, logits, K)).reshape(2, S, K)
    assert set(np.unique(z)) <= {0.0, 1.0}
    np.testing.assert_array_equal(z.sum(-1), 1.0)  # one class per group, exactly
    c = jax.random.normal(jax.random.PRNGKey(3), (2, S * K))
    g_sample = jax.grad(lambda lg: jnp.sum(c * cat.sample(key, lg, K)))(logits)
    g_probs = jax.grad(lambda lg: jnp.sum(c * cat.probs(lg, K)))(logits)
    np.testing.assert_allclose(g_sample, g_probs, rtol=1e-6, atol=1e-7)
    assert float(jnp.abs(g_sample).max()) > 0
    # the same through straight_through directly
    p = jnp.full((K,), 1.0 / K)
    onehot = jnp.eye(K)[1]
    np.testing.assert_array_equal(cat.straight_through(onehot, p), onehot)


def test_sample_frequencies_follow_the_probabilities():
    logits = cat.unimix_logits(jnp.array([[2.0, 0.0, -1.0, 0.5, -3.0] * S]), K, 0.01)
    keys = jax.random.split(jax.random.PRNGKey(4), 20_000)
    z = jax.vmap(lambda k: cat.sample(k, logits, K))(keys)
    freq = np.asarray(z).reshape(-1, S, K).mean(0)
    np.testing.assert_allclose(freq, np.exp(groups(logits))[0], atol=0.015)


def test_kl_and_entropy_against_closed_forms():
    p = 2.0 * jax.random.normal(jax.random.PRNGKey(5), (4, S * K))
    q = 2.0 * jax.random.normal(jax.random.PRNGKey(6), (4, S * K))
    lp, lq = np_log_softmax(groups(p)), np_log_softmax(groups(q))
    ref = (np.exp(lp) * (lp - lq)).sum((-2, -1))
    np.testing.assert_allclose(cat.categorical_kl(p, q, K), ref, rtol=1e-5)
    np.testing.assert_allclose(cat.categorical_kl(p, p, K), 0.0, atol=1e-6)
    assert np.all(np.asarray(cat.categorical_kl(p, q, K)) > 0)
    np.testing.assert_allclose(cat.categorical_entropy(p, K), -(np.exp(lp) * lp).sum((-2, -1)),
                               rtol=1e-5)
    np.testing.assert_allclose(cat.categorical_entropy(jnp.zeros((S * K,)), K), S * np.log(K),
                               rtol=1e-6)


def test_zero_state():
    st = cat.zero_state((2,), S, K, 7)
    assert st.logits.shape == st.stoch.shape == (2, S * K) and st.deter.shape == (2, 7)
    assert st.dist is st.logits
