"""HalfCheetah-v5, Hopper-v5 and Walker2d-v5 on MJX, with the paper's perturbations (Appendix C).

Described in full in ``docs/environments.md`` ("The locomotion robots").
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from hip_jax.checks import check_int
from hip_jax.config import DEFAULT_PERIOD
from hip_jax.envs import solver
from hip_jax.envs.base import State
from hip_jax.envs.perturbations import PerturbationConfig, Perturbations, parse_config


@dataclasses.dataclass(frozen=True)
class RobotSpec:
    """The Gymnasium v5 constants of one robot."""

    xml: str
    frame_skip: int
    ctrl_cost_weight: float
    feet: tuple[str, ...]
    forward_reward_weight: float = 1.0
    healthy_reward: float = 1.0
    healthy_z: tuple[float, float] | None = None  # None: never terminates
    healthy_angle: tuple[float, float] = (-math.inf, math.inf)
    healthy_state: tuple[float, float] = (-math.inf, math.inf)
    reset_noise: float = 5e-3
    normal_qvel_noise: bool = False
    clip_qvel: float | None = 10.0


ROBOTS = {
    "halfcheetah": RobotSpec(
        "half_cheetah.xml", 5, 0.1, feet=("bfoot", "ffoot"), healthy_reward=0.0,
        reset_noise=0.1, normal_qvel_noise=True, clip_qvel=None,
    ),
    "hopper": RobotSpec(
        "hopper.xml", 4, 1e-3, feet=("foot_geom",), healthy_z=(0.7, math.inf),
        healthy_angle=(-0.2, 0.2), healthy_state=(-100.0, 100.0),
    ),
    "walker2d": RobotSpec(
        "walker2d_v5.xml", 4, 1e-3, feet=("foot_geom", "foot_left_geom"),
        healthy_z=(0.8, 2.0), healthy_angle=(-1.0, 1.0),
    ),
}
EPISODE_LENGTH = 1000

GYMNASIUM_SOLVER = (100, 50)  # (opt.iterations, opt.ls_iterations): MuJoCo's, Gymnasium's
# The robot's (iterations, ls_iterations) when make() is given 0 (module docstring). Measured
# (benchmarks/solver_deviation.py, 400 Gymnasium states per robot): every state converges as at
# 100/50 (max |obs| deviation 1.3e-8 HalfCheetah, 2.2e-15 Hopper, 3.8e-13 Walker2d); one
# iteration less fails the 1e-4 test somewhere (HalfCheetah and Walker2d at 4, Hopper at 3), and
# a single line-search iteration can stall the solver (4/1: HalfCheetah 0.25, Walker2d 2.7).
SOLVER_DEFAULTS = {"halfcheetah": (5, 2), "hopper": (4, 2), "walker2d": (5, 2)}
# Faster settings that exceed the 1e-4 tolerance, with the max |obs| deviation of one env step
# from Gymnasium v5 measured over the same 400 states (most states match to 1e-14, a few, new
# contacts, do not; benchmarks/RESULTS.md "MJX solver settings"):
SOLVER_FAST = {
    "halfcheetah": {(4, 2): 4.0e-3, (3, 4): 3.4e-1, (2, 4): 7.6, (1, 4): 16.0},
    "hopper": {(3, 4): 1.5e-4, (2, 4): 2.5e-2, (1, 4): 3.7e-1},
    "walker2d": {(4, 2): 1.8e-2, (3, 4): 7.3e-2, (2, 4): 1.3, (1, 4): 5.0},
}


def asset_path(xml: str) -> str:
    """The path of a model file inside the installed gymnasium package."""
    import gymnasium

    return os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets", xml)


def _sane(x):
    """No NaN or infinity and nothing above MuJoCo's mjMAXVAL (1e10), as ``mj_checkAcc``."""
    return jnp.all(jnp.abs(x) <= 1e10)  # False for NaN as well


def _between(x, bounds):
    return (bounds[0] < x) & (x < bounds[1])


class LocomotionEnv:
    """One Gymnasium v5 robot on MJX (see the module docstring); follows ``base.Env``.

    Attributes:
      name, spec, config: the robot name, its :class:`RobotSpec`, the perturbation config.
      observation_size, action_size, task_size, episode_length, dt: see ``base.Env``.
      perturbations: the :class:`Perturbations` of this robot (``task_slices``, ``nominal()``).
      mj_model, mjx_model: the ``mujoco.MjModel`` and the base ``mjx.Model`` (solver options in
        ``opt``: ``iterations``, ``ls_iterations``, ``disableflags``).
    """

    def __init__(self, name: str, config: PerturbationConfig,
                 episode_length: int = EPISODE_LENGTH, solver_iterations: int = 0,
                 ls_iterations: int = 0, eulerdamp: bool = True):
        self.name, self.spec, self.config = name, ROBOTS[name], config
        self.mj_model = load_model(asset_path(self.spec.xml))
        solver.apply(self.mj_model, *resolve_solver(name, solver_iterations, ls_iterations),
                     eulerdamp)
        self.perturbations = Perturbations(config, self.mj_model, feet=self.spec.feet)
        local = jax.local_devices()[0]  # with several processes, jax.devices()[0] is not ours
        self.mjx_model = self.perturbations.prepare(
            mjx.put_model(self.mj_model, impl="jax", device=local))
        self._data0 = mjx.make_data(self.mjx_model, impl="jax", device=local)
        m = self.mj_model
        self.observation_size = m.nq - 1 + m.nv
        self.action_size = m.nu
        self.task_size = self.perturbations.task_size
        self.episode_length = int(episode_length)
        self.dt = float(m.opt.timestep) * self.spec.frame_skip

    def task_label(self, task) -> str | None:
        """``"target_velocity=2"``, ``"actuator=3"`` (the deactivated one), joined by ``", "``
        for both; None without either family (the other families vary continuously)."""
        task = np.asarray(task, np.float64)
        parts = []
        for family in ("target_velocity", "actuator"):
            where = self.perturbations.task_slices.get(family)
            if where is None or task.size == 0:
                continue
            value = task[where]
            if family == "target_velocity":
                parts.append(f"target_velocity={float(np.round(value[0], 3)):g}")
            else:
                parts.append(f"actuator={int(np.argmax(value))}")
        return ", ".join(parts) or None

    def __repr__(self) -> str:
        c, o = self.config, self.mj_model.opt
        return (f"LocomotionEnv({self.name!r}, perturbations={c.families}, "
                f"schedule={c.schedule!r}, period={c.period}, "
                f"solver={o.iterations}/{o.ls_iterations})")

    def model(self, params: dict):
        """The ``mjx.Model`` in force for ``params`` (the base model when no family changes it)."""
        return self.perturbations.model(self.mjx_model, params)

    def nominal_params(self) -> dict:
        """The unperturbed values of the configured families (``Perturbations.nominal``)."""
        return self.perturbations.nominal()

    def _obs(self, data) -> jax.Array:
        qvel = data.qvel
        if self.spec.clip_qvel is not None:
            qvel = jnp.clip(qvel, -self.spec.clip_qvel, self.spec.clip_qvel)
        return jnp.concatenate([data.qpos[1:], qvel])

    def _healthy(self, data) -> jax.Array:
        s = self.spec
        if s.healthy_z is None:
            return jnp.ones((), bool)
        state = jnp.concatenate([data.qpos, data.qvel])[2:]
        return (
            _between(data.qpos[1], s.healthy_z)
            & _between(data.qpos[2], s.healthy_angle)
            & jnp.all(_between(state, s.healthy_state))
        )

    def reset(self, key: jax.Array) -> State:
        """A new episode: fresh perturbation values and Gymnasium's reset noise."""
        return self._reset(key, self.perturbations.sample)

    def reset_evaluation(self, key: jax.Array, index: jax.Array, count: int) -> State:
        """Episode ``index`` of a fixed evaluation set of ``count``: the perturbation values of
        ``Perturbations.spread`` (target velocities spread over their range), the rest as
        :meth:`reset` draws it from ``key``."""
        return self._reset(key, lambda k: self.perturbations.spread(k, index, count))

    def reset_to(self, key: jax.Array, values: dict) -> State:
        """An episode whose perturbation values are ``values`` (``Perturbations.fixed``, held
        for the whole episode unless the schedule is ``intra``), the rest as :meth:`reset`."""
        return self._reset(key, lambda k: self.perturbations.fixed(k, values))

    def _reset(self, key: jax.Array, draw) -> State:
        k_state, k_params, k_qpos, k_qvel = jax.random.split(key, 4)
        params = draw(k_params)
        m, noise = self.mjx_model, self.spec.reset_noise
        qpos = m.qpos0 + jax.random.uniform(k_qpos, (m.nq,), minval=-noise, maxval=noise)
        if self.spec.normal_qvel_noise:
            qvel = noise * jax.random.normal(k_qvel, (m.nv,))
        else:
            qvel = jax.random.uniform(k_qvel, (m.nv,), minval=-noise, maxval=noise)
        data = self.perturbations.data(self._data0.replace(qpos=qpos, qvel=qvel), params)
        model = self.model(params)
        data = mjx.com_pos(model, mjx.kinematics(model, data))
        zero = jnp.zeros((), qpos.dtype)
        info = {"task": self.perturbations.task(params), "nan": zero, "x_velocity": zero}
        return State(data=data, obs=self._obs(data), reward=zero, done=zero, truncated=zero,
                     step=jnp.zeros((), jnp.int32), params=params, key=k_state, info=info)

    def step(self, state: State, action: jax.Array) -> State:
        """One environment step: ``frame_skip`` physics steps under the values in force."""
        action = jnp.asarray(action)
        if action.shape != (self.action_size,):
            raise ValueError(f"action of shape {action.shape} for {self.name}: expected "
                             f"({self.action_size},) (batch with jax.vmap or the wrapper)")
        s, params, pert = self.spec, state.params, self.perturbations
        model = self.model(params)
        data = pert.data(state.data, params).replace(ctrl=pert.ctrl(action, params))
        x_before = data.qpos[0]
        data = jax.lax.fori_loop(0, s.frame_skip, lambda _, d: mjx.step(model, d), data)
        x_velocity = (data.qpos[0] - x_before) / self.dt
        obs = self._obs(data)
        if "target_velocity" in pert.families:
            forward = -jnp.abs(x_velocity - params["target_velocity"])
        else:
            forward = x_velocity
        healthy = self._healthy(data)
        reward = (s.forward_reward_weight * forward + s.healthy_reward * healthy
                  - s.ctrl_cost_weight * jnp.sum(jnp.square(action)))
        done = (~healthy).astype(obs.dtype) if s.healthy_z is not None else jnp.zeros_like(reward)
        finite = (_sane(data.qpos) & _sane(data.qvel) & _sane(data.qacc)
                  & jnp.all(jnp.isfinite(obs)) & jnp.isfinite(reward))
        obs = jnp.where(finite, obs, 0.0)
        reward = jnp.where(finite, reward, 0.0).astype(obs.dtype)
        done = jnp.where(finite, done, 1.0).astype(obs.dtype)
        step = state.step + 1
        truncated = (step >= self.episode_length).astype(obs.dtype)
        new_params, key = pert.resample(params, state.key, step)
        if new_params is not params:
            data = pert.data(data, new_params)
        info = {
            "task": pert.task(new_params),
            "nan": (~finite).astype(obs.dtype),
            "x_velocity": jnp.where(finite, x_velocity, 0.0).astype(obs.dtype),
        }
        return State(data=data, obs=obs, reward=reward, done=done, truncated=truncated,
                     step=step, params=new_params, key=key, info=info)


def load_model(path: str) -> mujoco.MjModel:
    """The ``MjModel`` of a Gymnasium asset. MuJoCo's deprecation warning about the asset's own
    ``settotalmass`` attribute (HalfCheetah's model file, not ours to change; the total mass is
    set as before) is dropped; any other MuJoCo warning is re-issued as a Python warning."""
    caught: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(caught.append)
    try:
        model = mujoco.MjModel.from_xml_path(path)
    finally:
        mujoco.set_mju_user_warning(previous)
    for message in caught:
        if "settotalmass" not in message:
            warnings.warn(f"MuJoCo: {message}", stacklevel=2)
    return model


def resolve_solver(name: str, solver_iterations: int = 0, ls_iterations: int = 0):
    """``(iterations, ls_iterations)`` in force for robot ``name``: 0 takes its default."""
    default = SOLVER_DEFAULTS[name]
    return int(solver_iterations) or default[0], int(ls_iterations) or default[1]


def make(name: str, perturbations=(), schedule: str = "none", period: int = DEFAULT_PERIOD, *,
         episode_length: int = EPISODE_LENGTH, solver_iterations: int = 0,
         ls_iterations: int = 0, eulerdamp: bool = True, levels: int = 0,
         **ranges) -> LocomotionEnv:
    """A locomotion robot (one of :data:`ROBOTS`); see ``hip_jax.envs.make`` for the arguments.

    ``episode_length`` (environment steps before ``truncated``, default 1000) may be shortened.
    ``solver_iterations`` / ``ls_iterations`` (ints >= 1; 0: :data:`SOLVER_DEFAULTS`) and
    ``eulerdamp`` set the MuJoCo solver options (module docstring).
    """
    if name not in ROBOTS:
        raise ValueError(f"unknown robot {name!r}; allowed: {tuple(ROBOTS)}")
    check_int("episode_length", episode_length)
    solver.check(solver_iterations, ls_iterations, eulerdamp)
    config = parse_config(perturbations, schedule, period, levels, **ranges)
    return LocomotionEnv(name, config, episode_length, solver_iterations, ls_iterations,
                         bool(eulerdamp))
