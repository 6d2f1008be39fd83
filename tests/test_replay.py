"""Replay of steps: ring buffers per environment, windows inside one episode, short episodes,
exact contexts, overwriting, and the start flags the sampler draws from."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hip_jax.training import replay

OBS, A, K = 3, 2, 2
L, N = 6, 4


def rows_of(env_ids, episode, t):
    """A row per env whose values encode (env, episode, t): obs = (env, ep, t), action = (t, ep),
    reward = 100 * env + t, task = (ep, t); zeros at t = 0 except obs and task."""
    e = np.asarray(env_ids, np.float32)
    ep = np.asarray(episode, np.float32)
    t = np.asarray(t, np.float32)
    first = t == 0
    return replay.Steps(
        obs=jnp.asarray(np.stack([e, ep, t], -1)),
        action=jnp.asarray(np.where(first[:, None], 0.0, np.stack([t, ep], -1))),
        reward=jnp.asarray(np.where(first, 0.0, 100 * e + t)),
        terminal=jnp.zeros(len(e)), task=jnp.asarray(np.stack([ep, t], -1)))


def fill(lengths, capacity=64, seq_len=L, steps=None):
    """Environments 0 and 1 play episodes of the given agent-step lengths (each its own list),
    written as the trainer does (begin, then append every step, begin at each episode end).
    ``steps`` (default: the longest plan) agent steps are taken in every environment."""
    buf = replay.init(2, capacity, OBS, A, K, seq_len)
    begin, append = jax.jit(replay.begin), jax.jit(replay.append)
    buf = begin(buf, rows_of([0, 1], [0, 0], [0, 0]), jnp.ones(2, bool))
    plan = [list(x) for x in lengths]
    ep, t = [0, 0], [0, 0]
    for _ in range(steps or max(sum(x) for x in plan)):
        t = [t[i] + 1 for i in range(2)]
        buf = append(buf, rows_of([0, 1], ep, t))
        ended = [bool(plan[i]) and t[i] == plan[i][0] for i in range(2)]
        for i in range(2):
            if ended[i]:
                plan[i].pop(0)
                ep[i], t[i] = ep[i] + 1, 0
        buf = begin(buf, rows_of([0, 1], ep, [0, 0]), jnp.asarray(ended))
    return buf


@pytest.fixture(scope="module")
def buffer():
    # env 0: episodes of 12, 3 (short) and 20 steps, then one running; env 1: 5 (short), 30.
    return fill([[12, 3, 20], [5, 30]])


def decode(batch, b, length):
    return int(batch.obs[b, 0, 0]), int(batch.obs[b, 0, 1]), int(batch.obs[b, 0, 2])


def test_rows_positions_and_counts(buffer):
    """35 steps in each environment: env 0 plays 12, 3 and 20 (then a new episode has begun),
    env 1 plays 5 and 30; one row per step plus one per episode start."""
    assert list(np.asarray(buffer.count)) == [35 + 4, 35 + 3]
    np.testing.assert_array_equal(buffer.pos[1, :38],
                                  np.concatenate([np.arange(6), np.arange(31), [0]]))
    np.testing.assert_array_equal(buffer.episode[1, :38], [0] * 6 + [1] * 31 + [2])
    np.testing.assert_array_equal(buffer.row[1, :38], np.arange(38))
    assert list(np.asarray(buffer.head_episode)) == [3, 2]
    assert list(np.asarray(buffer.head_pos)) == [0, 0]


def test_start_flags(buffer):
    """Full windows of L rows inside an episode, and the first row of each short ended one."""
    s0 = np.flatnonzero(np.asarray(buffer.start[0]))
    s1 = np.flatnonzero(np.asarray(buffer.start[1]))
    # env 0: 12 steps -> rows 0..12 (starts 0..7); 3 -> rows 13..16 (4 rows < L: start 13,
    # masked after its end); 20 -> rows 17..37 (starts 17..32); row 38 begins a new episode
    np.testing.assert_array_equal(s0, list(range(0, 8)) + [13] + list(range(17, 33)))
    # env 1: 5 steps -> rows 0..5 (exactly L rows: start 0); 30 -> rows 6..36 (starts 6..31)
    np.testing.assert_array_equal(s1, [0] + list(range(6, 32)))
    assert int(replay.num_starts(buffer)) == len(s0) + len(s1)


def test_windows_stay_in_one_episode_and_contexts_are_exact():
    buf = fill([[12, 3, 20], [2, 30]], seq_len=L)
    batch = jax.jit(replay.sample, static_argnums=(2, 3, 4))(buf, jax.random.key(0), 600, L, N)
    seen_short = seen_partial_ctx = False
    for b in range(600):
        env, ep, k = decode(batch, b, L)
        rows = k + np.arange(L)
        mask = np.asarray(batch.mask[b])
        # the episode's length (agent steps), or None for a running one
        length = {0: [12, 3, 20, None], 1: [2, 30, None]}[env][ep]
        if length is not None and length + 1 < L:  # a short episode: from row 0, masked after
            assert k == 0
            np.testing.assert_array_equal(mask, (rows <= length).astype(np.float32))
            seen_short = True
        else:
            assert mask.all()
            if length is not None:
                assert k + L - 1 <= length
        valid = mask > 0
        np.testing.assert_array_equal(batch.obs[b, :, 0], np.where(valid, env, 0))
        np.testing.assert_array_equal(batch.obs[b, :, 2], np.where(valid, rows, 0))
        np.testing.assert_array_equal(batch.task[b, :, 0], np.where(valid, ep, 0))
        np.testing.assert_array_equal(batch.reward[b], np.where(valid & (rows > 0),
                                                                100 * env + rows, 0))
        # context j: the transition into row t = k - N + 1 + j of the same episode, t >= 1
        t = k - N + 1 + np.arange(N)
        m = t >= 1
        seen_partial_ctx |= 0 < m.sum() < N
        np.testing.assert_array_equal(batch.ctx_mask[b], m.astype(np.float32))
        np.testing.assert_array_equal(batch.ctx_next_obs[b, :, 2], np.where(m, t, 0))
        np.testing.assert_array_equal(batch.ctx_next_obs[b, :, 1], np.where(m, ep, 0))
        np.testing.assert_array_equal(batch.ctx_obs[b, :, 2], np.where(m, t - 1, 0))
        np.testing.assert_array_equal(batch.ctx_action[b, :, 0], np.where(m, t, 0))
        np.testing.assert_array_equal(batch.ctx_reward[b], np.where(m, 100 * env + t, 0))
    assert seen_short and seen_partial_ctx
    # the 600 draws cover nearly every one of the buffer's starts (uniform over them)
    drawn = {decode(batch, b, L) for b in range(600)}
    assert len(drawn) >= 0.9 * int(replay.num_starts(buf))


def test_overwriting_the_oldest_rows_masks_their_contexts():
    cap = 20
    buf = fill([[99], [99]], capacity=cap, steps=30)  # 31 rows of a running episode, 20 kept
    assert list(np.asarray(buf.count)) == [31, 31]
    kept = np.sort(np.asarray(buf.row[0]))
    np.testing.assert_array_equal(kept, np.arange(11, 31))
    starts = np.sort([int(buf.row[0, p]) for p in np.flatnonzero(np.asarray(buf.start[0]))])
    np.testing.assert_array_equal(starts, np.arange(11, 31 - L + 1))  # only surviving rows
    env = jnp.zeros((1,), jnp.int32)
    phys = jnp.asarray([11 % cap])  # the oldest surviving row: its predecessors are gone
    w = replay.window(buf, env, phys, L, N)
    assert float(w.mask.sum()) == L and float(w.ctx_mask.sum()) == 0
    phys = jnp.asarray([14 % cap])  # rows 11..14 survive: transitions into 12, 13, 14
    w = replay.window(buf, env, phys, L, N)
    np.testing.assert_array_equal(w.ctx_mask[0], [0, 1, 1, 1])
    np.testing.assert_array_equal(w.ctx_next_obs[0, :, 2], [0, 12, 13, 14])


def test_sampling_is_vmappable_and_an_empty_buffer_is_all_masked(buffer):
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    out = jax.vmap(lambda k: replay.sample(buffer, k, 2, L, N))(keys)
    assert out.obs.shape == (3, 2, L, OBS) and out.ctx_mask.shape == (3, 2, N)
    empty = replay.sample(replay.init(2, 16, OBS, A, K, L), keys[0], 2, L, N)
    assert float(empty.mask.sum()) == 0 and float(empty.ctx_mask.sum()) == 0
    assert float(jnp.abs(empty.obs).sum()) == 0


def test_bad_arguments_raise_value_error(buffer):
    with pytest.raises(ValueError, match="capacity=0"):
        replay.init(2, 0, OBS, A, K, L)
    with pytest.raises(ValueError, match="capacity=4 is invalid: allowed >= seq_len"):
        replay.init(2, 4, OBS, A, K, L)
    bad = rows_of([0, 1], [0, 0], [1, 1])
    with pytest.raises(ValueError, match="steps.obs"):
        replay.append(buffer, bad.replace(obs=bad.obs[:, :-1]))
    with pytest.raises(ValueError, match="steps.task"):
        replay.begin(buffer, bad.replace(task=bad.task[:1]), jnp.ones(2, bool))
    with pytest.raises(ValueError, match="length=7 is invalid: allowed the buffer's seq_len"):
        replay.sample(buffer, jax.random.PRNGKey(0), 2, L + 1, N)
    with pytest.raises(ValueError, match="context=0"):
        replay.sample(buffer, jax.random.PRNGKey(0), 2, L, 0)


def test_a_grown_buffer_is_the_buffer_of_the_larger_capacity(buffer):
    """An extended run's replay (hip_jax.runs.extension): growing a buffer that never
    wrapped gives, leaf for leaf, the buffer that had the larger capacity from the start, so
    every sample is the same; the same holds under a leading (seed) axis."""
    direct = fill([[12, 3, 20], [5, 30]], capacity=100)
    grown = replay.grow(buffer, 100)
    assert grown.capacity == 100
    for name, a in vars(direct).items():
        if name != "seq_len":
            np.testing.assert_array_equal(np.asarray(getattr(grown, name)), np.asarray(a), name)
    for k in range(4):
        key = jax.random.PRNGKey(k)
        a, b = replay.sample(buffer, key, 8, L, N), replay.sample(grown, key, 8, L, N)
        jax.tree_util.tree_map(np.testing.assert_array_equal, a, b)
    seeds = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), buffer)
    np.testing.assert_array_equal(replay.grow(seeds, 100).row[1], direct.row)
    assert replay.grow(buffer, buffer.capacity) is buffer
    with pytest.raises(ValueError, match="capacity=63 is invalid: allowed an integer >= the "
                                         "buffer's 64"):
        replay.grow(buffer, 63)
    wrapped = fill([[99], [99]], capacity=20, steps=30)
    with pytest.raises(ValueError, match="wrapped"):
        replay.grow(wrapped, 40)
