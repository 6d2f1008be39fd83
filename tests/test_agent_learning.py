"""Short learning runs of the world model. With a task-dependent reward, the inferred latent task
helps the world model predict held-out rewards (paper sections 3.1-3.2), compared with vanilla
Dreamer's model. With ``pcont=True``, the continuation model learns where Hopper falls.

Data: HalfCheetah with the target-velocity objective change (Appendix C.2), new target at every
reset (``schedule="inter"``), reward ``-|v_x - v_target| - 0.1 |a|^2``, collected with uniform
random actions in 40-step episodes. The observation does not contain the target: only the
context (whose transitions hold rewards) can reveal it.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hip_jax import envs
from hip_jax.config import AgentConfig, Config, EnvConfig, TrainConfig
from hip_jax.model import losses, update
from hip_jax.model.agent import Agent
from hip_jax.model.rssm import WorldModel, features, observe
from hip_jax.training import replay
from hip_jax.training.trainer import Trainer

STEPS_PER_EPISODE, TRAIN_EPISODES, TEST_EPISODES, UPDATES = 40, 64, 32, 400
ROWS = STEPS_PER_EPISODE + 1
TARGETS = (-6.0, 6.0)  # the paper's target-velocity range (the environment's default)


def collect(env, key, n):
    """``n`` random-action episodes in the storage convention of :mod:`hip_jax.training.replay`,
    and the x-velocity behind each reward."""
    reset_key, act_key = jax.random.split(key)
    s0 = jax.vmap(env.reset)(jax.random.split(reset_key, n))

    def step(s, k):
        a = jax.random.uniform(k, (n, env.action_size), minval=-1.0, maxval=1.0)
        s = jax.vmap(env.step)(s, a)
        return s, (s.obs, a, s.reward, s.done, s.info["task"], s.info["x_velocity"])

    _, (obs, act, rew, done, task, vx) = jax.lax.scan(
        step, s0, jax.random.split(act_key, STEPS_PER_EPISODE))
    rows = replay.episodes(
        replay.Steps(s0.obs, jnp.zeros_like(act[0]), jnp.zeros(n), jnp.zeros(n),
                     s0.info["task"]),
        replay.Steps(obs, act, rew, done, task))
    episodes = dict(vars(rows), length=jnp.full((n,), ROWS, jnp.int32))
    return episodes, jnp.swapaxes(vx, 0, 1)


@pytest.fixture(scope="module")
def data():
    env = envs.make("halfcheetah", perturbations=("target_velocity",), schedule="inter",
                    episode_length=STEPS_PER_EPISODE)
    n = TRAIN_EPISODES + TEST_EPISODES
    episodes, vx = jax.jit(lambda k: collect(env, k, n))(jax.random.PRNGKey(0))
    seq_len = AgentConfig.preset("tiny").seq_len
    split = lambda lo, hi: replay.from_episodes(
        **{k: v[lo:hi] for k, v in episodes.items()}, seq_len=seq_len)
    train, test = split(0, TRAIN_EPISODES), split(TRAIN_EPISODES, n)
    return env, train, test, np.asarray(vx[TRAIN_EPISODES:], np.float64)


def fit_world_model(agent: Agent, state, train: replay.Buffer, key, updates: int, metric: str):
    """``updates`` world-model steps on batches sampled from ``train``: ``(state, metric of
    each step)``."""
    cfg = agent.cfg

    def step(state, k):
        sample_key, update_key = jax.random.split(k)
        batch = replay.sample(train, sample_key, cfg.batch_size, cfg.seq_len, cfg.context_size)
        state, _, metrics = update.model_step(agent, state, batch, update_key)
        return state, metrics[metric]

    return jax.lax.scan(step, state, jax.random.split(key, updates))


def train_and_evaluate(source: str, env, train: replay.Buffer, test: replay.Buffer) -> float:
    cfg = dataclasses.replace(AgentConfig.preset("tiny"), task_source=source, batch_size=16,
                              model_lr=2e-3)
    agent = Agent(cfg, env.observation_size, env.action_size, env.task_size)

    @jax.jit
    def run(key):
        init_key, loop_key, eval_key = jax.random.split(key, 3)
        state, _ = fit_world_model(agent, agent.init(init_key), train, loop_key, UPDATES,
                                   "reward_mse")
        batch = replay.sample(test, eval_key, 256, cfg.seq_len, cfg.context_size)
        return losses.evaluate_model(agent, state.wm_params, batch, eval_key)["reward_mse"]

    return float(run(jax.random.PRNGKey(0)))


@pytest.mark.slow
def test_inferred_task_predicts_held_out_rewards_better_than_none(data):
    env, train, test, vx = data
    targets = np.asarray(train.task[:, 0, 0])
    assert targets.min() >= TARGETS[0] and targets.max() <= TARGETS[1] and targets.std() > 2.0
    # The best a task-blind predictor can do, even knowing v_x exactly: the variance of
    # -|v_x - v_target| over the target prior, averaged over the held-out steps (float64).
    grid = np.linspace(*TARGETS, 4001)
    blind = float(np.mean(np.var(-np.abs(vx.reshape(-1, 1) - grid), axis=1)))
    mse_none = train_and_evaluate("none", env, train, test)
    mse_inferred = train_and_evaluate("inferred", env, train, test)
    print(f"held-out reward MSE: none {mse_none:.4f}, inferred {mse_inferred:.4f}, "
          f"task-blind optimum {blind:.4f}")
    assert mse_inferred < 0.5 * mse_none
    assert mse_inferred < 0.5 * blind  # l carries task information the state lacks
    assert mse_none > 0.6 * blind  # and vanilla Dreamer has no way to it (finite-sample slack)


@pytest.mark.slow
def test_continuation_model_learns_where_hopper_falls():
    """Random-action Hopper steps from the trainer's own collection (auto-reset, terminal flags
    as stored in the replay): after 300 world-model updates the continuation model ranks the
    held-out terminal states below the living ones (AUC; a state-blind predictor has 0.5)."""
    agent_cfg = dataclasses.replace(AgentConfig.preset("tiny"), task_source="none",
                                    batch_size=16, model_lr=2e-3, pcont=True)
    train_n, test_n, steps = 64, 32, 60
    config = Config(env=EnvConfig(name="hopper", action_repeat=1), agent=agent_cfg,
                    train=TrainConfig(num_envs=train_n, episode_length=40))
    trainer = Trainer(config)
    agent, env = trainer.agent, trainer.env
    cfg = agent.cfg

    def random_steps(key, n):
        buf = replay.init(n, 2 * steps + 2, env.observation_size, env.action_size,
                          env.task_size, cfg.seq_len)
        buf, col = trainer.start_episodes(buf, key)
        return trainer.collect(None, buf, col, key, steps, "random")[0]

    @jax.jit
    def run(key):
        init_key, train_key, test_key, loop_key, eval_key = jax.random.split(key, 5)
        state = agent.init(init_key)
        train, test = random_steps(train_key, train_n), random_steps(test_key, test_n)
        state, losses = fit_world_model(agent, state, train, loop_key, 300, "pcont_loss")
        batch = replay.sample(test, eval_key, 256, cfg.seq_len, cfg.context_size)
        post, _ = observe(agent.model, state.wm_params, batch.obs, batch.action, None,
                          eval_key)
        logits = agent.model.apply(state.wm_params, features(post), None,
                                   method=WorldModel.pcont_logits)
        return batch, jax.nn.sigmoid(logits), losses

    batch, prob, losses = run(jax.random.PRNGKey(0))
    prob, valid = np.asarray(prob), np.asarray(batch.mask) > 0
    terminal = (np.asarray(batch.terminal) > 0) & valid
    alive = valid & ~terminal
    assert terminal.sum() >= 10  # Hopper falls in most random episodes
    # a terminal flag only on an episode's last valid row of the window
    last = valid.sum(1) - 1
    assert terminal.sum() == terminal[np.arange(len(last)), last].sum()
    auc = float(np.mean(prob[terminal][:, None] < prob[alive][None, :]))
    print(f"pcont AUC {auc:.3f}; mean at terminal {prob[terminal].mean():.3f}, "
          f"alive {prob[alive].mean():.3f}; loss {losses[:20].mean():.3f} -> "
          f"{losses[-20:].mean():.3f}")
    assert auc > 0.85  # measured 0.92-0.97 over four keys (episode replay, 2026-12-14)
    assert prob[terminal].mean() < prob[alive].mean() - 0.15 and prob[alive].mean() > 0.95
