"""Replay: ring-buffer insert, windows inside episodes, exact contexts and masks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hip_jax import replay

R, OBS, A, K = 24, 3, 2, 2  # rows per episode (T + 1), obs, action, task sizes
B, L, N = 512, 6, 4


def make_episodes(ids, lengths):
    """obs[e, t] = (id, t, -t), action[e, t] = (id, t), reward = id * 100 + t, task = (id, t)."""
    ids = np.asarray(ids, np.float32)
    e = len(ids)
    t = np.broadcast_to(np.arange(R, dtype=np.float32), (e, R))
    idc = np.broadcast_to(ids[:, None], (e, R))
    valid = t < np.asarray(lengths)[:, None]
    z = lambda x: np.where(valid.reshape(valid.shape + (1,) * (x.ndim - 2)), x, 0.0)
    obs = z(np.stack([idc, t, -t], -1))
    action = z(np.stack([idc, t], -1)) * (t[..., None] > 0)
    reward = z(idc * 100 + t) * (t > 0)
    terminal = np.zeros((e, R), np.float32)
    task = z(np.stack([idc, t], -1))
    return replay.Episodes(jnp.asarray(obs), jnp.asarray(action), jnp.asarray(reward),
                           jnp.asarray(terminal), jnp.asarray(task),
                           jnp.asarray(lengths, jnp.int32))


@pytest.fixture(scope="module")
def filled():
    buf = replay.init(4, R, OBS, A, K)
    insert = jax.jit(replay.insert)
    buf = insert(buf, make_episodes([1, 2, 3], [R, 10, 3]))
    buf = insert(buf, make_episodes([4, 5, 6], [R, 17, R]))  # overwrites slots 0 and 1
    return buf


@pytest.fixture(scope="module")
def batch(filled):
    sample = jax.jit(replay.sample, static_argnums=(2, 3, 4))
    return sample(filled, jax.random.PRNGKey(0), B, L, N)


def test_ring_buffer_overwrites_the_oldest(filled):
    assert int(filled.num_filled) == 4 and int(filled.next_index) == 2
    np.testing.assert_array_equal(filled.data.obs[:, 0, 0], [5, 6, 3, 4])
    np.testing.assert_array_equal(filled.data.length, [17, R, 3, R])


def test_sequences_stay_inside_one_episode(batch):
    lengths = {3: 3, 4: R, 5: 17, 6: R}
    ids = np.asarray(batch.obs[:, 0, 0])
    assert set(ids.astype(int)) == {3, 4, 5, 6}  # uniform over filled slots
    for b in range(B):
        ep, k = int(ids[b]), int(batch.obs[b, 0, 1])
        n_ep = lengths[ep]
        valid = np.arange(L) + k < n_ep
        np.testing.assert_array_equal(batch.mask[b], valid.astype(np.float32))
        if n_ep >= L:
            assert 0 <= k <= n_ep - L and valid.all()
        else:
            assert k == 0
        rows = k + np.arange(L)
        np.testing.assert_array_equal(batch.obs[b, :, 0], np.where(valid, ep, 0))
        np.testing.assert_array_equal(batch.obs[b, :, 1], np.where(valid, rows, 0))
        np.testing.assert_array_equal(batch.reward[b], np.where(valid & (rows > 0),
                                                                ep * 100 + rows, 0))
        np.testing.assert_array_equal(batch.action[b, :, 1], np.where(valid, rows, 0))
        np.testing.assert_array_equal(batch.task[b, :, 0], np.where(valid, ep, 0))


def test_starts_are_uniform_over_fitting_windows(batch):
    ids = np.asarray(batch.obs[:, 0, 0]).astype(int)
    starts = np.asarray(batch.obs[:, 0, 1]).astype(int)
    for ep, n_ep in ((4, R), (6, R)):
        s = starts[ids == ep]
        assert s.min() == 0 and s.max() == n_ep - L
        assert len(np.unique(s)) >= 0.8 * (n_ep - L + 1)


def test_contexts_are_the_n_preceding_transitions(batch):
    """Context j of a start k is the transition into row t = k - N + 1 + j: (obs[t-1],
    action[t], reward[t], obs[t]), present iff t >= 1; the newest arrives at obs[k]."""
    ids = np.asarray(batch.obs[:, 0, 0]).astype(int)
    seen_partial = False
    for b in range(B):
        ep, k = ids[b], int(batch.obs[b, 0, 1])
        t = k - N + 1 + np.arange(N)
        m = t >= 1
        seen_partial |= 0 < m.sum() < N
        np.testing.assert_array_equal(batch.ctx_mask[b], m.astype(np.float32))
        np.testing.assert_array_equal(batch.ctx_next_obs[b, :, 0], np.where(m, ep, 0))
        np.testing.assert_array_equal(batch.ctx_next_obs[b, :, 1], np.where(m, t, 0))
        np.testing.assert_array_equal(batch.ctx_obs[b, :, 1], np.where(m, t - 1, 0))
        np.testing.assert_array_equal(batch.ctx_obs[b, :, 2], np.where(m, 1 - t, 0))
        np.testing.assert_array_equal(batch.ctx_action[b, :, 1], np.where(m, t, 0))
        np.testing.assert_array_equal(batch.ctx_reward[b], np.where(m, ep * 100 + t, 0))
    assert seen_partial and np.any(batch.ctx_mask.sum(1) == 0)
    ctx = batch.context
    assert ctx.obs.shape == (B, N, OBS) and ctx.mask.shape == (B, N)


def test_sampling_is_vmappable_and_an_empty_buffer_is_all_masked(filled):
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    out = jax.vmap(lambda k: replay.sample(filled, k, 2, L, N))(keys)
    assert out.obs.shape == (3, 2, L, OBS) and out.ctx_mask.shape == (3, 2, N)
    empty = replay.sample(replay.init(2, R, OBS, A, K), keys[0], 2, L, N)
    assert float(empty.mask.sum()) == 0 and float(empty.ctx_mask.sum()) == 0
    assert float(jnp.abs(empty.obs).sum()) == 0


def test_bad_arguments_raise_value_error(filled):
    with pytest.raises(ValueError, match="capacity=0"):
        replay.init(0, R, OBS, A, K)
    with pytest.raises(ValueError, match="exceed the capacity"):
        replay.insert(filled, make_episodes([1, 2, 3, 4, 5], [R] * 5))
    bad = make_episodes([1], [R])
    with pytest.raises(ValueError, match="episodes.obs"):
        replay.insert(filled, bad.replace(obs=bad.obs[:, :-1]))
    with pytest.raises(ValueError, match="length=25"):
        replay.sample(filled, jax.random.PRNGKey(0), 2, R + 1, N)
    with pytest.raises(ValueError, match="context=0"):
        replay.sample(filled, jax.random.PRNGKey(0), 2, L, 0)
