"""Evaluation of a trained agent on tasks of one's choosing (``python -m hip_jax.evaluate``): the
evaluation policy of Algorithm 1 (lines 39-43; posterior mean of ``l``, no exploration noise)
on a grid or list of task values, or on the run's own fixed evaluation set, with the
standing-still return on the same episodes, the velocity the robot reached and, for
HiP-Dreamer, the posterior mean of ``l`` over each episode.

``--tasks`` (:func:`parse_tasks`): ``family=low:high:n`` (n evenly spaced values, ends
included), ``family=v1,v2,...``, or ``fixed`` (the run's evaluation set, the default). A family
is one the run's environment perturbs (``target_velocity`` a target in m/s, ``actuator`` the
index of the deactivated actuator, ``mass`` a scale of every body, ``joint`` a torque at every
joint, ``friction`` that of every foot, ``wind`` a force along x on every body:
``Perturbations.fixed``) or, for a DMC multi-task entry, ``skill=name,name``. Values outside
the training range are allowed (that is what the command is for).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from hip_jax.envs.locomotion import LocomotionEnv

# folded into a checkpoint's key for the episodes of a task grid (the fixed set uses the run's
# own evaluation keys where it can, :func:`chunk_keys`)
EVALUATE_FOLD = 0xE7A1


@dataclasses.dataclass(frozen=True)
class Tasks:
    """What to evaluate on: ``family`` None is the run's fixed evaluation set; otherwise one
    episode batch per value of ``values`` (``labels`` name them: the DMC skills' names)."""

    family: str | None = None
    values: tuple[float, ...] = ()
    labels: tuple[str, ...] = ()

    def label(self, i: int) -> str:
        return self.labels[i] if self.labels else f"{self.family}={self.values[i]:g}"


def _families(env) -> tuple[str, ...]:
    if isinstance(env, LocomotionEnv):
        return tuple(env.perturbations.families)
    return ("skill",) if getattr(env, "task_size", 0) > 1 else ()


def parse_tasks(spec: str | None, env) -> Tasks:
    """``--tasks`` for ``env`` (module docstring); a ``ValueError`` naming what is allowed."""
    if spec in (None, "", "fixed"):
        return Tasks()
    allowed = _families(env)
    family, sep, text = spec.partition("=")
    if not sep or not text:
        raise ValueError(f"--tasks {spec!r} is invalid: allowed fixed, family=low:high:n or "
                         f"family=v1,v2,... with a family of {list(allowed)}")
    if family not in allowed:
        raise ValueError(f"--tasks family {family!r} is invalid for {env!r}: allowed one of "
                         f"{list(allowed)}")
    if family == "skill":
        names = [n for n in text.split(",") if n]
        bad = [n for n in names if n not in env.tasks]
        if bad or not names:
            raise ValueError(f"--tasks skill={text!r} is invalid: allowed skills of "
                             f"{list(env.tasks)}")
        return Tasks("skill", tuple(float(env.tasks.index(n)) for n in names), tuple(names))
    try:
        if ":" in text:
            low, high, n = text.split(":")
            low, high, count = float(low), float(high), int(n)
            if count < 1 or not np.isfinite([low, high]).all():
                raise ValueError
            values = np.linspace(low, high, count) if count > 1 else np.asarray([low])
        else:
            values = np.asarray([float(v) for v in text.split(",") if v])
            if not values.size or not np.isfinite(values).all():
                raise ValueError
    except ValueError:
        raise ValueError(f"--tasks {spec!r} is invalid: allowed {family}=low:high:n (finite "
                         f"numbers, n >= 1) or {family}=v1,v2,...") from None
    if family == "actuator":
        nu = env.action_size
        if not all(float(v).is_integer() and 0 <= v < nu for v in values):
            raise ValueError(f"--tasks {spec!r} is invalid: allowed actuator indices "
                             f"0..{nu - 1}")
    return Tasks(family, tuple(float(v) for v in values))


def chunk_keys(key: jax.Array, active: int) -> tuple[jax.Array, jax.Array]:
    """The key chain of ``Trainer.chunk`` from the key it starts from: every active epoch keeps
    the first of ``split(key, 3)``, then ``(next key, evaluation key) = split(key)``. With the
    key of checkpoint c - 1 it gives the evaluation key of chunk c (tested against the log)."""
    for _ in range(int(active)):
        key = jax.random.split(key, 3)[0]
    nxt, eval_key = jax.random.split(key)
    return nxt, eval_key


def episodes(trainer, agent_state, key: jax.Array, tasks: Tasks, per_task: int,
             video: bool = False) -> dict:
    """One seed's evaluation episodes (vmap it over seeds): per episode ``returns``, ``still``
    (zero actions on the same episode), ``length`` (env steps), ``task`` (the oracle vector at
    the first step), ``velocity`` (mean x-velocity, locomotion) with ``velocity_trace`` [E, T]
    (0 past the episode's end), and for HiP-Dreamer ``latent`` (the posterior mean of ``l``
    averaged over the episode); with ``video`` also ``qpos`` [E, T, nq] and ``reward_trace``
    [E, T]. A grid's episodes are task-major: value i at ``i * per_task``. The fixed set is
    :meth:`Trainer.evaluate`'s (its keys give its returns)."""
    t = trainer.config.train
    if tasks.family is None:
        num, spec = t.eval_episodes, t.eval_tasks
    else:
        num = len(tasks.values) * per_task
        values = jnp.repeat(jnp.asarray(tasks.values, jnp.float32), per_task)
        spec = {tasks.family: values.astype(jnp.int32) if tasks.family == "skill" else values}
    loco = isinstance(trainer.env, LocomotionEnv)
    extras = (("x_velocity",) if loco else ()) + (("qpos",) if video else ())
    _, lengths, rec = trainer.run_episodes(agent_state, key, num, trace=True, tasks=spec,
                                           extras=extras)
    still, _ = trainer.run_episodes(None, key, num, "still", tasks=spec)
    alive = rec["alive"]
    steps = jnp.maximum(alive.sum(0), 1.0)
    out = dict(returns=(rec["reward"] * alive).sum(0), still=still, task=rec["task"][0],
               length=lengths * trainer.config.env.action_repeat)
    if loco:
        out["velocity"] = (rec["x_velocity"] * alive).sum(0) / steps
        out["velocity_trace"] = jnp.swapaxes(rec["x_velocity"] * alive, 0, 1)
    if video:
        steps_ = trainer.episode_steps
        out["qpos"] = jnp.swapaxes(rec["qpos"][:steps_], 0, 1)
        out["reward_trace"] = jnp.swapaxes((rec["reward"] * alive)[:steps_], 0, 1)
    if trainer.config.agent.task_source == "inferred":
        out["latent"] = (rec["task_input"] * alive[..., None]).sum(0) / steps[:, None]
    return out
