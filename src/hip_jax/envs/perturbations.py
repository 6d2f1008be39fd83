"""Perturbation families and schedules of the non-stationary environments (paper, Appendix C;
the whole reference: ``docs/environments.md``).

A family (``wind``, ``joint``, ``actuator``, ``mass``, ``friction``, ``target_velocity``) is
sampled into ``State.params[family]`` and applied inside the compiled step, so every environment
of a vmapped batch carries its own values, uniform in the family's range (:data:`DEFAULT_RANGES`)
or over ``levels`` evenly spaced values. The oracle task vector ``State.info["task"]``
concatenates them in the order of :data:`FAMILIES`. A mass change recomputes the five derived
quantities ``mj_setConst`` would (mujoco issue #1607); ``friction`` rewrites the floor's friction
so that a foot's can go below it. Schedules: ``none``, ``inter`` (drawn at reset) and ``intra``
(also every ``period`` environment steps). :meth:`Perturbations.spread` gives the fixed
evaluation sets.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from hip_jax.checks import check_int
from hip_jax.config import DEFAULT_PERIOD, SCHEDULES
from hip_jax.pytree import tree_where

FAMILIES = ("wind", "joint", "actuator", "mass", "friction", "target_velocity")
DEFAULT_RANGES = {
    "wind": (-10.0, 10.0),
    "joint": (-20.0, 20.0),
    "mass": (0.1, 2.5),
    "friction": (0.1, 3.9),
    "target_velocity": (-6.0, 6.0),
}
MASS_SUBSETS = ("random", "all")
OPTIONS = tuple(DEFAULT_RANGES) + ("mass_subset",)
_POSITIVE = ("mass", "friction")


@dataclasses.dataclass(frozen=True)
class PerturbationConfig:
    """A validated perturbation configuration (see :func:`parse_config`)."""

    families: tuple[str, ...] = ()
    schedule: str = "none"
    period: int = DEFAULT_PERIOD
    ranges: tuple[tuple[str, tuple[float, float]], ...] = ()
    mass_subset: str = "random"
    levels: int = 0

    def range(self, family: str) -> tuple[float, float]:
        return dict(self.ranges)[family]


def _bad(what, value, allowed) -> ValueError:
    return ValueError(f"{what} {value!r} is not allowed; allowed: {allowed}")


def _parse_range(name: str, value) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r}: expected a pair (low, high) of numbers") from None
    if not (math.isfinite(low) and math.isfinite(high)):
        raise ValueError(f"{name}={value!r}: low and high must be finite")
    if low > high:
        raise ValueError(f"{name}={value!r}: low {low} > high {high}; need low <= high")
    if name in _POSITIVE and low <= 0:
        raise ValueError(f"{name}={value!r}: low must be > 0 (a {name} of 0 or less is invalid)")
    return low, high


def parse_config(perturbations=(), schedule="none", period=DEFAULT_PERIOD, levels=0,
                 **options) -> PerturbationConfig:
    """Validates the perturbation arguments of ``make``; every error is a ``ValueError``.

    Args:
      perturbations: family names (one string or an iterable of them), from :data:`FAMILIES`.
      schedule: one of :data:`SCHEDULES`; ``"none"`` allows no family.
      period: environment steps between intra-episode resamples, an int > 0.
      levels: 0 (values continuous in the range) or k >= 2 (uniform over k evenly spaced values
        of the range, ends included).
      **options: ``<family>=(low, high)`` to override a range of :data:`DEFAULT_RANGES`, and
        ``mass_subset`` (one of :data:`MASS_SUBSETS`); only for families that are requested.
    """
    if isinstance(perturbations, str):
        perturbations = (perturbations,)
    if not isinstance(perturbations, Iterable):
        raise ValueError(f"perturbations={perturbations!r}: expected a tuple of family names")
    perturbations = tuple(perturbations)
    for f in perturbations:
        if f not in FAMILIES:
            raise _bad("perturbation family", f, FAMILIES)
    dup = sorted({f for f in perturbations if perturbations.count(f) > 1})
    if dup:
        raise ValueError(f"perturbation families {dup} are given more than once")
    if not isinstance(schedule, str) or schedule not in SCHEDULES:
        raise _bad("schedule", schedule, SCHEDULES)
    check_int("period", period)
    if schedule == "none" and perturbations:
        raise ValueError(
            f"perturbations {perturbations} need a schedule: pick schedule='inter' (new values "
            "at every reset) or 'intra' (also every `period` steps); 'none' is the nominal robot"
        )
    families = tuple(f for f in FAMILIES if f in perturbations)
    for k in options:
        if k not in OPTIONS:
            raise _bad("keyword", k, OPTIONS + ("episode_length",))
        fam = "mass" if k == "mass_subset" else k
        if fam not in families:
            raise ValueError(f"{k}={options[k]!r} is given but family {fam!r} is not in "
                             f"perturbations={perturbations}")
    ranges = tuple(
        (f, _parse_range(f, options.get(f, DEFAULT_RANGES[f])))
        for f in families if f in DEFAULT_RANGES
    )
    subset = options.get("mass_subset", "random")
    if subset not in MASS_SUBSETS:
        raise _bad("mass_subset", subset, MASS_SUBSETS)
    check_int("levels", levels, 0, "0 (continuous values) or an integer >= 2")
    if levels == 1:
        raise ValueError("levels=1 is invalid: allowed 0 (continuous values) or an integer >= 2")
    return PerturbationConfig(families, schedule, int(period), ranges, subset, int(levels))


class Perturbations:
    """The families of a :class:`PerturbationConfig` bound to one MuJoCo model.

    Args:
      config: the validated configuration.
      mj_model: the robot's ``mujoco.MjModel`` (read, never modified).
      feet: names of the geoms whose ground friction the ``friction`` family sets.
      floor: name of the ground geom.
    """

    def __init__(self, config: PerturbationConfig, mj_model: mujoco.MjModel,
                 feet: tuple[str, ...] = (), floor: str = "floor"):
        self.config = config
        self.families = config.families
        m = mj_model
        self.nbody, self.nu = m.nbody - 1, m.nu
        if {"joint", "actuator"} & set(self.families):
            if m.nu == 0 or np.any(m.actuator_trntype != mujoco.mjtTrn.mjTRN_JOINT):
                raise ValueError("families 'joint' and 'actuator' need joint actuators")
        if "actuator" in self.families and (
            np.any(m.actuator_biastype != 0) or np.any(m.actuator_dyntype != 0)
        ):
            raise ValueError("family 'actuator' needs plain motors (no bias, no dynamics)")
        joint_act = m.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT
        jnt = np.clip(m.actuator_trnid[:, 0], 0, max(m.njnt - 1, 0))
        self._act_dof = np.where(joint_act, m.jnt_dofadr[jnt] if m.njnt else 0, -1)
        self._init_friction(m, feet, floor)
        if "mass" in self.families:
            self._init_mass(m)
        sizes = {"wind": 3 * self.nbody, "joint": self.nu, "actuator": self.nu,
                 "mass": self.nbody, "friction": len(self._feet), "target_velocity": 1}
        self.task_slices, start = {}, 0
        for f in self.families:
            self.task_slices[f] = slice(start, start + sizes[f])
            start += sizes[f]
        self.task_size = start

    # -- construction helpers ------------------------------------------------------------------
    def _init_friction(self, m, feet, floor):
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(m.ngeom)]
        if "friction" in self.families:
            missing = [g for g in (*feet, floor) if g not in names]
            if not feet or missing:
                raise ValueError(f"family 'friction' needs foot and floor geoms; missing {missing}")
        self._feet = np.array([names.index(g) for g in feet if g in names], dtype=np.int32)
        fr = np.array(m.geom_friction, dtype=np.float64)
        if floor in names:
            fl = names.index(floor)
            self.nominal_friction = np.maximum(fr[self._feet, 0], fr[fl, 0])
            fr = np.maximum(fr, fr[fl][None])
            fr[fl] = 0.0
        else:
            self.nominal_friction = fr[self._feet, 0]
        self._geom_friction = fr

    def _init_mass(self, m):
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)  # kinematics at qpos0, as mj_setConst
        nb, nv = m.nbody, m.nv
        jac = np.zeros((nb, 6, nv))
        kmat = np.zeros((nb, nv, nv))
        for b in range(1, nb):
            jp, jr = np.zeros((3, nv)), np.zeros((3, nv))
            mujoco.mj_jacBodyCom(m, d, jp, jr, b)
            rot = d.ximat[b].reshape(3, 3)
            inertia = rot @ np.diag(m.body_inertia[b]) @ rot.T
            kmat[b] = m.body_mass[b] * jp.T @ jp + jr.T @ inertia @ jr
            jac[b] = np.concatenate([jp, jr])
        self._jac, self._kmat = jac, kmat
        self._armature = np.array(m.dof_armature, dtype=np.float64)
        self._moving = (m.body_weldid != 0).astype(np.float64)  # mj_setConst: 0 for static bodies
        sub = np.zeros((nb, nb))  # sub[i, j] = 1 if body j is in the subtree of body i
        for j in range(nb):
            i = j
            while True:
                sub[i, j] = 1.0
                if i == 0:
                    break
                i = m.body_parentid[i]
        self._subtree = sub
        avg = np.eye(nv)  # dof_invweight0: free and ball joints average their dofs
        for j in range(m.njnt):
            a = m.jnt_dofadr[j]
            groups = {0: [range(a, a + 3), range(a + 3, a + 6)], 1: [range(a, a + 3)]}
            for g in groups.get(int(m.jnt_type[j]), []):
                g = list(g)
                avg[np.ix_(g, g)] = 1.0 / len(g)
        self._dof_avg = avg
        moment = np.zeros((m.nu, nv))  # actuator moments at qpos0 (joint transmissions)
        self._joint_act = m.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT
        for i in np.flatnonzero(self._joint_act):
            moment[i, self._act_dof[i]] = m.actuator_gear[i, 0]
        self._moment = moment
        self._acc0 = np.array(m.actuator_acc0, dtype=np.float64)
        self._mass0 = np.array(m.body_mass, dtype=np.float64)
        self._inertia0 = np.array(m.body_inertia, dtype=np.float64)

    # -- parameters ----------------------------------------------------------------------------
    def nominal(self) -> dict:
        """The unperturbed values of every family (target velocity 0)."""
        values = {
            "wind": np.zeros((self.nbody, 3)),
            "joint": np.zeros((self.nu,)),
            "actuator": np.zeros((self.nu,)),
            "mass": np.ones((self.nbody,)),
            "friction": self.nominal_friction,
            "target_velocity": np.zeros(()),
        }
        return {f: jnp.asarray(values[f], dtype=float) for f in self.families}

    def _uniform(self, key: jax.Array, shape, low: float, high: float) -> jax.Array:
        """Uniform in ``[low, high]``, or over the config's evenly spaced levels of it."""
        k = self.config.levels
        if k >= 2:
            return low + (high - low) * jax.random.randint(key, shape, 0, k).astype(float) / (k - 1)
        return jax.random.uniform(key, shape, minval=low, maxval=high)

    def sample(self, key: jax.Array) -> dict:
        """Draws every family's values (a dict keyed by family)."""
        out = {}
        keys = dict(zip(FAMILIES, jax.random.split(key, len(FAMILIES)), strict=True))
        for f in self.families:
            k = keys[f]
            low, high = self.config.range(f) if f in DEFAULT_RANGES else (0.0, 1.0)
            uni = lambda shape, k=k, low=low, high=high: self._uniform(k, shape, low, high)
            if f == "wind":
                out[f] = uni((self.nbody, 3))
            elif f == "joint":
                out[f] = uni((self.nu,))
            elif f == "actuator":
                out[f] = jax.nn.one_hot(jax.random.randint(k, (), 0, self.nu), self.nu)
            elif f == "mass":
                k1, k2, k3 = jax.random.split(k, 3)
                scale = self._uniform(k1, (self.nbody,), low, high)
                if self.config.mass_subset == "all":
                    chosen = jnp.ones((self.nbody,), bool)
                else:
                    count = jax.random.randint(k2, (), 1, self.nbody + 1)
                    chosen = jax.random.permutation(k3, self.nbody) < count
                out[f] = jnp.where(chosen, scale, 1.0)
            elif f == "friction":
                out[f] = uni((len(self._feet),))
            else:
                out[f] = uni(())
        return out

    def spread(self, key: jax.Array, index: jax.Array, count: int) -> dict:
        """The values of episode ``index`` (int, may be traced) of a fixed evaluation set of
        ``count`` episodes (module docstring): :meth:`sample` with the scalar and one-hot
        families spread over their range instead of drawn."""
        out = self.sample(key)
        index = jnp.asarray(index)
        if "target_velocity" in self.families:
            low, high = self.config.range("target_velocity")
            k = self.config.levels
            q = (index % k) / (k - 1) if k >= 2 else (index + 0.5) / count
            out["target_velocity"] = (low + (high - low) * q).astype(out["target_velocity"].dtype)
        if "actuator" in self.families:
            out["actuator"] = jax.nn.one_hot(index % self.nu, self.nu)
        return out

    def fixed(self, key: jax.Array, values: dict) -> dict:
        """:meth:`sample` with the families of ``values`` (family -> a scalar, may be traced) set
        to them: ``target_velocity`` the target, ``actuator`` the index of the deactivated one,
        ``mass`` the scale of every body, ``joint`` the torque at every joint, ``friction`` that
        of every foot, ``wind`` a force along x on every body (the task of
        ``python -m hip_jax.evaluate --tasks``)."""
        out = self.sample(key)
        for family, value in values.items():
            if family not in self.families:
                raise ValueError(f"task family {family!r} is invalid: allowed one of "
                                 f"{self.families}")
            value = jnp.asarray(value, out[family].dtype)
            if family == "actuator":
                out[family] = jax.nn.one_hot(value.astype(jnp.int32), self.nu)
            elif family == "wind":
                out[family] = jnp.zeros_like(out[family]).at[:, 0].set(value)
            else:
                out[family] = jnp.broadcast_to(value, out[family].shape)
        return out

    def task(self, params: dict) -> jax.Array:
        """The oracle task vector ``[task_size]`` of the values in force (Appendix C)."""
        parts = [jnp.ravel(params[f]) for f in self.families]
        return jnp.concatenate(parts) if parts else jnp.zeros((0,))

    def resample(self, params: dict, key: jax.Array, step: jax.Array):
        """The intra-episode schedule: new values when ``step`` is a multiple of ``period``.

        Returns ``(params, key)``; a no-op (same objects) unless the schedule is ``intra``.
        """
        if self.config.schedule != "intra" or not self.families:
            return params, key
        key, sub = jax.random.split(key)
        change = (step % self.config.period) == 0
        return tree_where(change, self.sample(sub), params), key

    # -- application ---------------------------------------------------------------------------
    def prepare(self, mx):
        """The base ``mjx.Model`` for these families (the friction rewrite, see module doc)."""
        if "friction" in self.families:
            return mx.replace(geom_friction=jnp.asarray(self._geom_friction, dtype=float))
        return mx

    def model(self, mx, params: dict):
        """The ``mjx.Model`` in force: only the fields the chosen families change are replaced."""
        fields = {}
        if "mass" in self.families:
            fields.update(self._mass_fields(params["mass"]))
        if "friction" in self.families:
            fr = jnp.asarray(self._geom_friction, dtype=float)
            fields["geom_friction"] = fr.at[self._feet, 0].set(params["friction"])
        return mx.replace(**fields) if fields else mx

    def _mass_fields(self, scale: jax.Array) -> dict:
        s = jnp.concatenate([jnp.ones((1,), scale.dtype), scale])
        mass = jnp.asarray(self._mass0, scale.dtype) * s
        mmat = jnp.einsum("b,bij->ij", s, self._kmat) + jnp.diag(self._armature)
        minv = jnp.linalg.inv(mmat)
        jac_minv = jnp.einsum("bki,ij,bkj->bk", self._jac, minv, self._jac)  # diag of J M^-1 J'
        invweight = jnp.stack([jac_minv[:, :3].mean(-1), jac_minv[:, 3:].mean(-1)], axis=-1)
        acc0 = jnp.linalg.norm(jnp.asarray(self._moment, scale.dtype) @ minv, axis=-1)
        acc0 = jnp.where(self._joint_act, acc0, self._acc0)  # others: kept at compile time
        return {
            "body_mass": mass,
            "body_inertia": jnp.asarray(self._inertia0, scale.dtype) * s[:, None],
            "body_subtreemass": jnp.asarray(self._subtree, scale.dtype) @ mass,
            "body_invweight0": invweight * self._moving[:, None],
            "dof_invweight0": jnp.asarray(self._dof_avg, scale.dtype) @ jnp.diag(minv),
            "dof_M0": jnp.diag(mmat),
            "actuator_acc0": acc0,
        }

    def data(self, d, params: dict):
        """Writes the forces in force (``wind``, ``joint``) into the ``mjx.Data``."""
        if "wind" in self.families:
            xfrc = jnp.zeros_like(d.xfrc_applied).at[1:, :3].set(params["wind"])
            d = d.replace(xfrc_applied=xfrc)
        if "joint" in self.families:
            qfrc = jnp.zeros_like(d.qfrc_applied).at[self._act_dof].add(params["joint"])
            d = d.replace(qfrc_applied=qfrc)
        return d

    def ctrl(self, action: jax.Array, params: dict) -> jax.Array:
        """The control written to ``data.ctrl``: the deactivated actuator gets 0."""
        if "actuator" in self.families:
            return action * (1.0 - params["actuator"])
        return action
