"""Collection in the step-counted protocol: the acting context FIFO equals the
context the replay gives for a window starting at the same row, the oracle label stored with a
row is the task in force when it was produced, and episodes run on across calls.

Hopper (it falls, so episodes end and restart inside the run) with its mass perturbation
resampled every 4 environment steps, i.e. at the end of every second agent step (action repeat
2): the tiny preset, HiP-Dreamer acting.
"""

import jax
import numpy as np
import pytest

from hip_jax import experiments
from hip_jax.training import replay
from hip_jax.training.trainer import Trainer

STEPS = 60


@pytest.fixture(scope="module")
def collected():
    config = experiments.build("hopper_mass_intra", "hip", "tiny", ["env.period=4"])
    trainer = Trainer(config)
    ts = jax.jit(trainer.init)(jax.random.key(0))
    step = jax.jit(lambda a, b, c, k: trainer.collect(a, b, c, k, 1, "explore"))
    buf, col = ts.buffer, ts.collector
    records = []
    for k in jax.random.split(jax.random.key(1), STEPS):
        # the row holding each environment's current observation, and what acting sees there
        phys = np.asarray((buf.count - 1) % buf.capacity)
        records.append((phys, jax.device_get(col.policy.context), np.asarray(col.env.obs)))
        buf, col, _ = step(ts.agent, buf, col, k)
    return trainer, jax.device_get(buf), records


def test_fifo_at_step_k_equals_the_replay_context_of_a_window_at_k(collected):
    trainer, buf, records = collected
    cfg = trainer.config.agent
    window = jax.jit(replay.window, static_argnums=(3, 4))
    fills = set()
    for phys, fifo, obs in records:
        for e in range(buf.num_envs):
            np.testing.assert_array_equal(buf.obs[e, phys[e]], obs[e])  # the current obs
            w = window(buf, np.asarray([e]), np.asarray([phys[e]]), cfg.seq_len,
                       cfg.context_size)
            for name, ctx in (("obs", w.ctx_obs), ("action", w.ctx_action),
                              ("reward", w.ctx_reward), ("next_obs", w.ctx_next_obs),
                              ("mask", w.ctx_mask)):
                np.testing.assert_array_equal(ctx[0], getattr(fifo, name)[e], err_msg=name)
            fills.add(int(fifo.mask[e].sum()))
    # seen: empty contexts (episode starts), partial ones and full ones
    assert {0, cfg.context_size} <= fills and len(fills) > 3


def test_episodes_restart_inside_the_run_with_clean_first_rows(collected):
    trainer, buf, _ = collected
    ended = 0
    for e in range(buf.num_envs):
        n = int(buf.count[e])
        pos, term = buf.pos[e, :n], buf.terminal[e, :n]
        firsts = np.flatnonzero(pos == 0)
        np.testing.assert_array_equal(buf.action[e, firsts], 0.0)
        np.testing.assert_array_equal(buf.reward[e, firsts], 0.0)
        # a terminal row is always the last row of its episode
        t = np.flatnonzero(term > 0)
        assert np.all(pos[np.minimum(t + 1, n - 1)] == 0) or t.size == 0
        ended += t.size
    assert ended >= 2  # Hopper fell during collection


def test_oracle_label_is_the_task_in_force_when_the_row_was_produced(collected):
    """Changes happen at the end of agent steps 2, 4, ...: rows 1 and 2 of an episode carry the
    reset's task, rows 3 and 4 the first resampled one, and so on (the task resampled after a
    row belongs to the next row)."""
    _, buf, _ = collected
    checked = 0
    for e in range(buf.num_envs):
        n = int(buf.count[e])
        pos, task = buf.pos[e, :n], buf.task[e, :n]
        for r in range(1, n):
            if pos[r] == 0:
                continue
            changed = not np.array_equal(task[r], task[r - 1])
            assert changed == (pos[r] >= 3 and pos[r] % 2 == 1), (e, r, pos[r])
            checked += 1
    assert checked > 50
