"""The four DMC domains on MJX: models, observations, reward features and initial states.

Models come from the installed dm_control package (``dm_control.suite.<domain>
.get_model_and_assets()``); the files are never copied. Changes applied to the compiled
``MjModel``, each documented where it is made:

* pendulum: the XML enables the energy flag, which MJX does not implement and no reward reads;
  it is cleared.
* TD-MPC2's task models (used when a task list contains a TD-MPC2 task): cheetah's and walker's
  floor planes are twice as long (200 and 500 half-length instead of 100 and 250; planes are
  infinite for collision, so this is visual only). Their actuators are dm_control's: the stored
  ``tdmpc2/envs/tasks/walker.xml`` (nicklashansen/tdmpc2) has ``<motor ctrlrange="-1 1">`` and
  dm_control's gears, so every walker task, dm_control's and TD-MPC2's, acts with the same
  torque and a multi-task walker benchmark changes only the reward. Ball-in-cup's and
  pendulum's TD-MPC2 models are dm_control's.

Observations are dm_control's proprioceptive observation dicts, flattened in dict order.
Initial states follow each dm_control (or TD-MPC2) ``initialize_episode`` in distribution.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import importlib
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from hip_jax.envs import solver

# dm_control's control timesteps (cheetah and pendulum: the physics timestep, 1 substep).
CONTROL_TIMESTEP = {"cheetah": 0.01, "walker": 0.025, "ball_in_cup": 0.02, "pendulum": 0.02}
_FLOOR = {"cheetah": ("ground", 200.0), "walker": ("floor", 500.0)}  # TD-MPC2's floor lengths
_CHEETAH_SETTLE_STEPS = 200  # dm_control's cheetah lets the random pose settle before t = 0
_CUP_BALL_BOX = ((-0.2, 0.2), (0.2, 0.5))  # ball_x, ball_z qpos ranges of the cup's reset


@dataclasses.dataclass(frozen=True, eq=False)
class DomainModel:
    """A compiled domain: the MuJoCo model, its MJX copy and the constants its functions read.

    Attributes:
      name: dm_control domain name.
      mj_model: the (modified) ``mujoco.MjModel``.
      model: its ``mjx.Model``.
      n_sub_steps: physics steps per environment step (control / physics timestep).
      dt: control timestep in seconds.
      ids: names -> body / site / dof / geom indices the features read.
      const: numpy constants of the initial-state sampler.
    """

    name: str
    mj_model: Any
    model: Any
    n_sub_steps: int
    dt: float
    ids: dict
    const: dict


def _name2id(m, kind, name):
    i = mujoco.mj_name2id(m, kind, name)
    if i < 0:
        raise ValueError(f"the model has no {kind} named {name!r}")
    return i


@functools.cache
def _dm_control_model(domain: str):
    suite = importlib.import_module(f"dm_control.suite.{domain}")
    xml, assets = suite.get_model_and_assets()
    return mujoco.MjModel.from_xml_string(xml, assets)


def load_mj_model(domain: str, tdmpc2: bool = False, ctrl_scale: float = 1.0, **solver_options):
    """dm_control's model of ``domain`` as an ``MjModel``, with the changes described above.

    ``solver_options``: ``solver_iterations``, ``ls_iterations``, ``eulerdamp`` of
    :mod:`hip_jax.envs.solver` (0 / True: the model file's).
    """
    if domain not in CONTROL_TIMESTEP:
        raise ValueError(f"unknown DMC domain {domain!r}; allowed: {tuple(CONTROL_TIMESTEP)}")
    solver.check(**solver_options)
    m = copy.copy(_dm_control_model(domain))
    solver.apply(m, **solver_options)
    m.opt.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_ENERGY)
    if tdmpc2 and domain in _FLOOR:
        geom, length = _FLOOR[domain]
        m.geom_size[_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, geom), 0] = length
    if ctrl_scale != 1.0:
        m.actuator_ctrlrange[:] *= ctrl_scale
    return m


def _joint_sampler(m, rotational: bool):
    """Per-qpos (mask, low, high) of dm_control's joint randomisers (hinge and slide joints).

    ``rotational=False``: the limited joints uniformly in their range (cheetah's
    ``initialize_episode``). ``rotational=True``: additionally unlimited hinges uniformly in
    [-pi, pi] (``randomizers.randomize_limited_and_rotational_joints``: walker, pendulum).
    """
    mask = np.zeros(m.nq, bool)
    low, high = np.zeros(m.nq), np.zeros(m.nq)
    hinge, slide = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)
    for j in range(m.njnt):
        kind, adr = int(m.jnt_type[j]), m.jnt_qposadr[j]
        if kind not in (hinge, slide):
            raise ValueError(f"joint {j} of type {kind} is not supported (hinge or slide only)")
        if m.jnt_limited[j]:
            mask[adr], (low[adr], high[adr]) = True, m.jnt_range[j]
        elif rotational and kind == hinge:
            mask[adr], low[adr], high[adr] = True, -np.pi, np.pi
    return dict(mask=mask, low=low, high=high)


def _cup_boxes(m):
    """Ball-qpos proposal boxes of the cup reset: anywhere, and the part that can be in target.

    The in-target box is the set of ball positions with |target - ball| < target size - ball size
    (``in_target``) at the cup's rest position, intersected with the reset's ball box; sampling
    it and rejecting as dm_control does draws exactly from the same conditional distribution.
    """
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    target = _name2id(m, mujoco.mjtObj.mjOBJ_SITE, "target")
    ball = _name2id(m, mujoco.mjtObj.mjOBJ_BODY, "ball")
    half = (
        m.site_size[target, [0, 2]] - m.geom_size[_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ball"), 0]
    )
    centre = d.site_xpos[target, [0, 2]] - d.xpos[ball, [0, 2]]
    box = np.array(_CUP_BALL_BOX)
    inside = np.stack(
        [np.maximum(box[:, 0], centre - half), np.minimum(box[:, 1], centre + half)], 1
    )
    if np.any(inside[:, 0] >= inside[:, 1]):
        raise ValueError("ball_in_cup: the target region does not meet the reset box")
    qadr = [m.jnt_qposadr[_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in ("ball_x", "ball_z")]
    return dict(box=box, inside=inside, ball_qpos=np.array(qadr))


def _ids(m, domain):
    body = lambda n: _name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)
    dof = lambda n: m.jnt_dofadr[_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]
    if domain == "cheetah":
        return {n: body(n) for n in ("torso", "bfoot", "ffoot")}
    if domain == "walker":
        names = ("torso", "left_foot", "right_foot", "left_thigh", "right_thigh")
        return {n: body(n) for n in names}
    if domain == "ball_in_cup":
        return dict(
            ball=body("ball"),
            target=_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "target"),
            ball_dofs=np.array([dof("ball_x"), dof("ball_z")]),
            # in_target's margins: target half-size (x, z) minus the ball radius.
            half=m.site_size[_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "target"), [0, 2]]
            - m.geom_size[_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ball"), 0],
        )
    return dict(pole=body("pole"), hinge=dof("hinge"))


def build(domain: str, tdmpc2: bool = False, ctrl_scale: float = 1.0,
          **solver_options) -> DomainModel:
    """Compile ``domain`` for MJX. ``tdmpc2``, ``ctrl_scale``, ``solver_options``: see
    :func:`load_mj_model`."""
    m = load_mj_model(domain, tdmpc2, ctrl_scale, **solver_options)
    dt = CONTROL_TIMESTEP[domain]
    n_sub = int(round(dt / m.opt.timestep))
    if abs(n_sub * m.opt.timestep - dt) > 1e-9:
        raise ValueError(f"{domain}: control timestep {dt} is not a multiple of {m.opt.timestep}")
    if domain == "ball_in_cup":
        const = _cup_boxes(m)
    else:
        const = _joint_sampler(m, rotational=domain != "cheetah")
    mx = mjx.put_model(m, impl="jax", device=jax.local_devices()[0])  # ours, of several processes
    return DomainModel(domain, m, mx, n_sub, dt, _ids(m, domain), const)


def _field(d, name: str):
    """A field of ``mjx.Data`` that newer MJX keeps under ``d._impl`` (JAX backend), else ``d``."""
    impl = getattr(d, "_impl", None)
    return getattr(impl if impl is not None and hasattr(impl, name) else d, name)


def refresh(dm: DomainModel, d):
    """Recompute what observations and rewards read at the current ``qpos``/``qvel``.

    ``mjx.step`` leaves positions (``xpos``, ``xmat``, ``site_xpos``) and subtree velocities at
    the state before integration; dm_control's step ends with ``mj_step1``, which brings them to
    the new state. This is the part of ``mj_step1`` the observations and rewards need.
    """
    m = dm.model
    d = mjx.kinematics(m, d)
    if dm.name in ("cheetah", "walker"):
        d = mjx.subtree_vel(m, mjx.com_vel(m, mjx.com_pos(m, d)))
    return d


def observation(dm: DomainModel, d) -> jax.Array:
    """dm_control's observation dict, flattened in order (float32)."""
    if dm.name == "cheetah":  # position (qpos without rootx), velocity
        parts = [d.qpos[1:], d.qvel]
    elif dm.name == "walker":  # orientations (xx, xz of bodies 1:), height, velocity
        torso = dm.ids["torso"]
        parts = [d.xmat[1:, 0][:, jnp.array([0, 2])].ravel(), d.xpos[torso, 2:3], d.qvel]
    elif dm.name == "ball_in_cup":  # position, velocity
        parts = [d.qpos, d.qvel]
    else:  # pendulum: orientation (zz, xz of the pole), velocity
        pole = dm.ids["pole"]
        parts = [jnp.stack([d.xmat[pole, 2, 2], d.xmat[pole, 0, 2]]), d.qvel]
    return jnp.concatenate(parts).astype(jnp.float32)


def features(dm: DomainModel, d) -> dict:
    """The physics quantities the rewards read (see :mod:`hip_jax.envs.dmc.tasks`)."""
    i = dm.ids
    if dm.name == "cheetah":
        return dict(
            speed=_field(d, "subtree_linvel")[i["torso"], 0],
            angmom=_field(d, "subtree_angmom")[i["torso"], 1],
            z_torso=d.xpos[i["torso"], 2],
            z_bfoot=d.xpos[i["bfoot"], 2],
            z_ffoot=d.xpos[i["ffoot"], 2],
        )
    if dm.name == "walker":
        z = lambda n: d.xpos[i[n], 2]
        return dict(
            height=z("torso"),
            upright=d.xmat[i["torso"], 2, 2],
            hvel=_field(d, "subtree_linvel")[i["torso"], 0],
            z_lfoot=z("left_foot"),
            z_rfoot=z("right_foot"),
            z_lthigh=z("left_thigh"),
            z_rthigh=z("right_thigh"),
        )
    if dm.name == "ball_in_cup":
        to_target = (
            d.site_xpos[i["target"]][jnp.array([0, 2])] - d.xpos[i["ball"]][jnp.array([0, 2])]
        )
        inside = jnp.all(jnp.abs(to_target) < jnp.asarray(i["half"], to_target.dtype))
        return dict(
            ball_to_target=to_target,
            in_target=inside.astype(to_target.dtype),
            ball_vel=d.qvel[jnp.asarray(i["ball_dofs"])],
        )
    return dict(vertical=d.xmat[i["pole"], 2, 2], angvel=d.qvel[i["hinge"]])


def _penetrating(dm: DomainModel, d) -> jax.Array:
    """dm_control's ``physics.data.ncon > 0`` after ``after_reset``: any contact at dist < 0.

    ``d`` must have current kinematics (geom poses).
    """
    return jnp.any(_field(mjx.collision(dm.model, d), "contact").dist < 0)


def _init_cup(dm: DomainModel, key, d, p_in_target):
    """dm_control's catch / TD-MPC2's spin reset: a collision-free uniform ball position.

    With probability ``p_in_target`` (spin: 0.9) the position must also be in the target;
    rejection sampling (``lax.while_loop``), proposing from the in-target box in that case.
    """
    c = dm.const
    want_in, key = jax.random.uniform(key) < p_in_target, jax.random.fold_in(key, 1)
    low = jnp.where(want_in, c["inside"][:, 0], c["box"][:, 0])
    high = jnp.where(want_in, c["inside"][:, 1], c["box"][:, 1])
    adr = jnp.asarray(c["ball_qpos"])

    def propose(key):
        q = jax.random.uniform(key, (2,), d.qpos.dtype, low, high)
        cand = mjx.kinematics(dm.model, d.replace(qpos=d.qpos.at[adr].set(q)))
        inside = features(dm, cand)["in_target"] > 0
        return cand, ~_penetrating(dm, cand) & (inside | ~want_in)

    def body(carry):
        key, _, _ = carry
        key, sub = jax.random.split(key)
        cand, ok = propose(sub)
        return key, cand, ok

    key, sub = jax.random.split(key)
    first, ok = propose(sub)
    _, d, _ = jax.lax.while_loop(lambda c: ~c[2], body, (key, first, ok))
    return d


def init(dm: DomainModel, key, d, p_in_target=0.0):
    """A random initial state as dm_control's ``initialize_episode`` draws it.

    cheetah: limited joints uniform in range, then 200 physics steps with zero control, time 0.
    walker, pendulum: limited joints uniform in range, unlimited hinges uniform in [-pi, pi].
    ball_in_cup: see :func:`_init_cup`. ``d`` is a fresh ``mjx.make_data`` (qpos0, zero velocity).
    dm_control ends its reset with ``mj_forward``; here :func:`refresh` brings what observations
    and rewards read up to date (the next ``mjx.step`` recomputes everything else from the state).
    """
    if dm.name == "ball_in_cup":
        d = _init_cup(dm, key, d, p_in_target)
    else:
        c = dm.const
        q = jax.random.uniform(key, (dm.mj_model.nq,), d.qpos.dtype, c["low"], c["high"])
        d = d.replace(qpos=jnp.where(c["mask"], q, d.qpos))
        if dm.name == "cheetah":
            d = jax.lax.fori_loop(0, _CHEETAH_SETTLE_STEPS, lambda _, x: mjx.step(dm.model, x), d)
            d = d.replace(time=jnp.zeros_like(d.time))
    return refresh(dm, d)
