"""A short learning run: with a task-dependent reward, the inferred latent task helps the world
model predict held-out rewards (paper section 3.1-3.2), compared with vanilla Dreamer's model.

The data come from a small point mass of our own (the perturbed MJX locomotion environments
are tested elsewhere and are too slow to collect from on this CPU budget): a 1-D mass driven by
random actions, velocity v' = 0.8 v + 0.6 a, reward -|v' - v_target| with a target velocity
drawn per episode from U[-2, 2] (the paper's target-velocity objective change, inter-episodic).
The observation holds position and velocity but not the target: only the context (which holds
rewards) can reveal it.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hip_jax import replay
from hip_jax.agent import Agent
from hip_jax.config import AgentConfig

ROWS, STEPS = 41, 400  # rows per episode (40 agent steps), world-model updates


def point_mass_episodes(seed: int, n: int) -> replay.Episodes:
    rng = np.random.default_rng(seed)
    obs = np.zeros((n, ROWS, 2), np.float32)
    action = np.zeros((n, ROWS, 1), np.float32)
    reward = np.zeros((n, ROWS), np.float32)
    target = rng.uniform(-2.0, 2.0, size=n).astype(np.float32)
    x, v = rng.normal(size=n) * 0.1, rng.normal(size=n) * 0.1
    obs[:, 0] = np.stack([x, v], -1)
    for t in range(1, ROWS):
        a = rng.uniform(-1.0, 1.0, size=n)
        v = 0.8 * v + 0.6 * a
        x = 0.9 * x + 0.1 * v
        obs[:, t] = np.stack([x, v], -1)
        action[:, t, 0] = a
        reward[:, t] = -np.abs(v - target)
    task = np.broadcast_to(target[:, None, None], (n, ROWS, 1)).copy()
    return replay.Episodes(jnp.asarray(obs), jnp.asarray(action), jnp.asarray(reward),
                           jnp.zeros((n, ROWS)), jnp.asarray(task),
                           jnp.full((n,), ROWS, jnp.int32))


def train_and_evaluate(source: str, train: replay.Buffer, test: replay.Buffer) -> float:
    cfg = dataclasses.replace(AgentConfig.preset("tiny"), task_source=source, batch_size=16,
                              model_lr=2e-3)
    agent = Agent(cfg, obs_size=2, action_size=1, task_size=1)

    @jax.jit
    def run(key):
        init_key, loop_key, eval_key = jax.random.split(key, 3)

        def step(state, k):
            sample_key, update_key = jax.random.split(k)
            batch = replay.sample(train, sample_key, cfg.batch_size, cfg.seq_len,
                                  cfg.context_size)
            state, _, metrics = agent.model_step(state, batch, update_key)
            return state, metrics["reward_mse"]

        state, _ = jax.lax.scan(step, agent.init(init_key), jax.random.split(loop_key, STEPS))
        batch = replay.sample(test, eval_key, 256, cfg.seq_len, cfg.context_size)
        return agent.evaluate_model(state.wm_params, batch, eval_key)["reward_mse"]

    return float(run(jax.random.PRNGKey(0)))


@pytest.mark.slow
def test_inferred_task_predicts_held_out_rewards_better_than_none():
    train = replay.insert(replay.init(64, ROWS, 2, 1, 1), point_mass_episodes(0, 64))
    test = replay.insert(replay.init(32, ROWS, 2, 1, 1), point_mass_episodes(1, 32))
    # The best any task-blind predictor can do: the variance of -|v - v_target| over the
    # target prior at each held-out velocity, averaged (float64, a fine grid over U[-2, 2]).
    v = np.asarray(test.data.obs[:, 1:, 1], np.float64).reshape(-1, 1)
    blind = float(np.mean(np.var(-np.abs(v - np.linspace(-2.0, 2.0, 2001)), axis=1)))
    mse_none = train_and_evaluate("none", train, test)
    mse_inferred = train_and_evaluate("inferred", train, test)
    print(f"held-out reward MSE: none {mse_none:.4f}, inferred {mse_inferred:.4f}, "
          f"task-blind optimum {blind:.4f}")
    assert mse_inferred < 0.5 * mse_none
    assert mse_inferred < 0.5 * blind  # l carries task information the state lacks
    assert mse_none > 0.8 * blind  # and vanilla Dreamer has no way to it
