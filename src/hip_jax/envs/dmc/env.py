"""DMC single tasks and the paper's DMC multi-task benchmarks on MJX (Appendix C.2).

Names (see :func:`names`):
  single tasks ``{domain}_{task}``: ``cheetah_run``, ``cheetah_stand_front``, ``walker_walk``,
  ``walker_headstand``, ``cup_catch``, ``cup_spin``, ``pendulum_swingup``, ... (every task of
  :data:`hip_jax.envs.dmc.tasks.TASKS`); ``task_size`` 0.
  multi-task benchmarks ``cheetah_4``, ``cheetah_10``, ``walker_4``, ``walker_8``, ``cup_2``,
  ``pendulum_2`` (the paper's Table "Multi-task benchmarks"), and the reduced ``cheetah_2`` (run,
  run backwards) and ``walker_2`` (walk, walk backwards): each episode draws one task
  uniformly with the reset key (inter-episodic objective change); the oracle task vector
  ``info["task"]`` is the one-hot task id (Appendix C.2: "a unique one-hot vector").

Every environment follows :class:`hip_jax.envs.base.Env`: one environment step is dm_control's
control step (``n_sub_steps`` MJX physics steps), episodes are 1000 steps (``truncated`` is set at
the last one), there is no termination except a non-finite physics state (``done`` and
``info["nan"]``). ``State.params["task"]`` holds the task id; the reward is a ``lax.switch`` over
the task list. Actions are clipped to [-1, 1] and multiplied by the task's ``action_scale``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from hip_jax.checks import check_int
from hip_jax.envs import solver
from hip_jax.envs.base import State
from hip_jax.envs.dmc import domains
from hip_jax.envs.dmc.tasks import BENCHMARKS, PREFIX, REDUCED, TASKS

EPISODE_LENGTH = 1000


def _single_names() -> dict[str, tuple[str, tuple[str, ...]]]:
    return {f"{PREFIX[d]}_{t}": (d, (t,)) for d, tasks in TASKS.items() for t in tasks}


def _table() -> dict[str, tuple[str, tuple[str, ...]]]:
    """name -> (domain, tasks): the single tasks, the paper's multi-task benchmarks, then the
    reduced two-skill ones."""
    return {**_single_names(), **BENCHMARKS, **REDUCED}


def names() -> tuple[str, ...]:
    """Every DMC environment name, in :func:`_table`'s order."""
    return tuple(_table())


class DMCEnv:
    """A DMC domain with a list of tasks (one task: a single-task environment).

    Attributes:
      domain: dm_control domain name (``cheetah``, ``walker``, ``ball_in_cup``, ``pendulum``).
      tasks: the task names, in task-id order.
      observation_size, action_size, task_size, episode_length, dt: see ``base.Env``.
      n_sub_steps: physics steps per environment step.
      mj_model, model: the ``mujoco.MjModel`` and its ``mjx.Model``.
    """

    def __init__(self, domain: str, tasks, episode_length: int = EPISODE_LENGTH,
                 solver_iterations: int = 0, ls_iterations: int = 0, eulerdamp: bool = True):
        if domain not in TASKS:
            raise ValueError(f"unknown DMC domain {domain!r}; allowed: {tuple(TASKS)}")
        tasks = (tasks,) if isinstance(tasks, str) else tuple(tasks)
        bad = [t for t in tasks if t not in TASKS[domain]]
        if bad or not tasks:
            raise ValueError(
                f"unknown {domain} task(s) {bad or tasks!r}; allowed: {tuple(TASKS[domain])}"
            )
        if len(set(tasks)) != len(tasks):
            raise ValueError(f"repeated task in {tasks!r}; each task may appear once")
        check_int("episode_length", episode_length)
        solver.check(solver_iterations, ls_iterations, eulerdamp)
        specs = [TASKS[domain][t] for t in tasks]
        scale = np.array([s.action_scale for s in specs], np.float32)
        self.domain, self.tasks = domain, tasks
        self._dm = domains.build(
            domain, tdmpc2=any(s.source == "tdmpc2" for s in specs), ctrl_scale=float(scale.max()),
            solver_iterations=solver_iterations, ls_iterations=ls_iterations, eulerdamp=eulerdamp,
        )
        self._rewards = [s.reward for s in specs]
        self._action_scale = scale
        self._p_in_target = np.array([s.p_in_target for s in specs], np.float32)
        self.mj_model, self.model = self._dm.mj_model, self._dm.model
        self.n_sub_steps, self.dt = self._dm.n_sub_steps, self._dm.dt
        self.action_size = int(self.mj_model.nu)
        self.task_size = len(tasks) if len(tasks) > 1 else 0
        self.episode_length = int(episode_length)
        self._template = mjx.make_data(self.model, impl="jax", device=jax.local_devices()[0])
        self.observation_size = int(jax.eval_shape(self.observation, self._template).shape[0])

    def __repr__(self) -> str:
        return f"DMCEnv({self.domain!r}, {self.tasks!r}, episode_length={self.episode_length})"

    def task_label(self, task) -> str | None:
        """The name of the skill whose one-hot ``task`` is (None for a single task)."""
        task = np.asarray(task)
        return self.tasks[int(np.argmax(task))] if self.task_size and task.size else None

    # ---- pure functions -------------------------------------------------------------------
    def sample_task(self, key: jax.Array) -> jax.Array:
        """The task id an episode reset with ``key`` plays: uniform over the task list."""
        return jax.random.randint(key, (), 0, len(self.tasks), dtype=jnp.int32)

    def reset(self, key: jax.Array) -> State:
        """A new episode; the task is ``sample_task(split(key)[0])``."""
        k_task, k_rest = jax.random.split(key)
        return self.reset_to_task(k_rest, self.sample_task(k_task))

    def reset_evaluation(self, key: jax.Array, index: jax.Array, count: int) -> State:
        """Episode ``index`` of a fixed evaluation set of ``count``: task ``index mod
        len(tasks)``, so every task is played when ``count >= len(tasks)``."""
        return self.reset_to_task(jax.random.split(key)[1], jnp.asarray(index) % len(self.tasks))

    def reset_to(self, key: jax.Array, values: dict) -> State:
        """An episode of the skill ``values["skill"]`` (a task id, may be traced): the task of
        ``python -m hip_jax.evaluate --tasks skill=...``, as :meth:`reset_evaluation` plays it."""
        if set(values) != {"skill"}:
            raise ValueError(f"task families {sorted(values)} are invalid for {self!r}: allowed "
                             "['skill']")
        return self.reset_to_task(jax.random.split(key)[1], values["skill"])

    def reset_to_task(self, key: jax.Array, task) -> State:
        """A new episode of task id ``task`` (int in [0, len(tasks)); traced values are clipped)."""
        if isinstance(task, (int, np.integer)) and not 0 <= task < len(self.tasks):
            raise ValueError(f"task id {task} out of range; allowed: 0..{len(self.tasks) - 1}")
        task = jnp.clip(jnp.asarray(task, jnp.int32), 0, len(self.tasks) - 1)
        k_init, k_env = jax.random.split(key)
        p_in = jnp.asarray(self._p_in_target)[task]
        data = domains.init(self._dm, k_init, self._template, p_in)
        zero = jnp.zeros((), jnp.float32)
        return State(
            data=data,
            obs=self.observation(data),
            reward=zero,
            done=zero,
            truncated=zero,
            step=jnp.zeros((), jnp.int32),
            params={"task": task},
            key=k_env,
            info={"task": self._oracle(task), "nan": zero},
        )

    def step(self, state: State, action: jax.Array) -> State:
        """One control step: ``n_sub_steps`` physics steps, then observation and reward."""
        action = jnp.asarray(action)
        if action.shape != (self.action_size,):
            raise ValueError(
                f"action shape {action.shape} does not match ({self.action_size},) of {self!r}"
            )
        task = state.params["task"]
        scale = jnp.asarray(self._action_scale)[task]
        ctrl = jnp.clip(action, -1.0, 1.0).astype(state.data.ctrl.dtype) * scale
        data = state.data.replace(ctrl=ctrl)
        data = jax.lax.fori_loop(0, self.n_sub_steps, lambda _, d: mjx.step(self.model, d), data)
        data = domains.refresh(self._dm, data)
        obs, reward = self.observation(data), self.reward(data, task)
        bad = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel)))
        bad = bad | ~jnp.all(jnp.isfinite(obs)) | ~jnp.isfinite(reward)
        steps = state.step + 1
        return state.replace(
            data=data,
            obs=jnp.where(bad, 0.0, obs),
            reward=jnp.where(bad, 0.0, reward).astype(jnp.float32),
            done=bad.astype(jnp.float32),
            truncated=(steps >= self.episode_length).astype(jnp.float32),
            step=steps,
            info={**state.info, "nan": bad.astype(jnp.float32)},
        )

    def observation(self, data) -> jax.Array:
        """dm_control's flattened observation at ``data`` (positions must be current)."""
        return domains.observation(self._dm, data)

    def features(self, data) -> dict:
        """The physics quantities the rewards read, at ``data``."""
        return domains.features(self._dm, data)

    def reward(self, data, task) -> jax.Array:
        """The reward of task id ``task`` at ``data``: ``lax.switch`` over the task list."""
        f = self.features(data)
        if len(self._rewards) == 1:
            return jnp.asarray(self._rewards[0](f), jnp.float32)
        branches = [lambda f, r=r: jnp.asarray(r(f), jnp.float32) for r in self._rewards]
        return jax.lax.switch(task, branches, f)

    def task_rewards(self, data) -> jax.Array:
        """The rewards of every task of the list at ``data``, ``[len(tasks)]``."""
        f = self.features(data)
        return jnp.stack([jnp.asarray(r(f), jnp.float32) for r in self._rewards])

    def data_at(self, qpos: jax.Array, qvel: jax.Array):
        """An ``mjx.Data`` at ``qpos``/``qvel`` with what observations and rewards read computed.

        (Kinematics and subtree velocities, :func:`domains.refresh`; forces are not.)
        """
        data = self._template.replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel))
        return domains.refresh(self._dm, data)

    def _oracle(self, task) -> jax.Array:
        if self.task_size == 0:
            return jnp.zeros((0,), jnp.float32)
        return jax.nn.one_hot(task, self.task_size, dtype=jnp.float32)


def make_multitask(domain: str, tasks, episode_length: int = EPISODE_LENGTH,
                   **solver_options) -> DMCEnv:
    """A multi-task DMC environment over any task list of one domain (task ids in list order).

    ``solver_options``: ``solver_iterations``, ``ls_iterations``, ``eulerdamp``
    (:mod:`hip_jax.envs.solver`).
    """
    return DMCEnv(domain, tasks, episode_length, **solver_options)


def make(name: str, **kwargs) -> DMCEnv:
    """The DMC environment ``name`` (one of :func:`names`).

    Keywords: ``episode_length``; ``solver_iterations``, ``ls_iterations`` (0: the model file's,
    100 and 50) and ``eulerdamp`` (:mod:`hip_jax.envs.solver`).
    """
    allowed = ("episode_length", *solver.KEYWORDS)
    bad = [k for k in kwargs if k not in allowed]
    if bad:
        raise ValueError(
            f"unknown keyword(s) {bad} for DMC environment {name!r}; allowed: {allowed}"
        )
    table = _table()
    if name not in table:
        raise ValueError(f"unknown DMC environment {name!r}; allowed: {names()}")
    domain, tasks = table[name]
    return DMCEnv(domain, tasks, **kwargs)
