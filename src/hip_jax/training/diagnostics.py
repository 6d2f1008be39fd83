"""Diagnostics of task inference and of the reward model, computed at every evaluation.

Described in full in ``docs/design.md`` ("Evaluation diagnostics").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["CHANGE_WINDOW", "change_metrics", "evaluation_metrics", "heldout_r2", "linear_r2",
           "solve_spd"]

# Task dimensions whose sum of squares about the mean is below this fraction of their sum of
# squares about zero count as constant (float32 rounding of the mean of a constant).
CONSTANT_TOL = 1e-8
# Environment steps after a task change that count as "just after" it (the claims issue's 50).
CHANGE_WINDOW = 50


def solve_spd(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a^-1 b`` for a small symmetric positive-definite ``a [n, n]`` and ``b [n, m]``.

    Gauss-Jordan elimination without pivoting (stable for SPD matrices) in plain XLA ops: the
    LAPACK custom calls of ``jnp.linalg`` split a vmapped batch over XLA's CPU thread pool, and
    two of them at once can deadlock a two-thread pool (NOTES.md, "The CPU hang").
    """
    n = a.shape[0]
    m = jnp.concatenate([a, b], axis=1)

    def body(k, m):
        row = m[k] / m[k, k]
        m = m - m[:, k][:, None] * row[None, :]
        return m.at[k].set(row)

    return jax.lax.fori_loop(0, n, body, m)[:, n:]


def _fit(x: jax.Array, y: jax.Array, w: jax.Array, ridge: float):
    """Ridge least squares with intercept of ``y`` on ``x`` over the rows of weight ``w`` (0/1);
    ``predict(x) -> y`` of the fitted map. ``x`` is standardised on those rows first."""
    n = jnp.maximum(w.sum(), 1.0)
    wc = w[:, None]
    mx, my = (wc * x).sum(0) / n, (wc * y).sum(0) / n
    scale = jnp.maximum(jnp.sqrt((((x - mx) * wc) ** 2).sum(0) / n), 1e-6)
    xs = (x - mx) / scale * wc
    gram = xs.T @ xs + ridge * n * jnp.eye(x.shape[1], dtype=jnp.float32)
    beta = solve_spd(gram, xs.T @ ((y - my) * wc))
    return lambda x_new: my + ((x_new - mx) / scale) @ beta


def _clean(x, y, mask):
    w = (mask > 0).astype(jnp.float32)
    x = jnp.where(w[:, None] > 0, x.astype(jnp.float32), 0.0)
    y = jnp.where(w[:, None] > 0, y.astype(jnp.float32), 0.0)
    return x, y, w


def _pooled(y: jax.Array, w: jax.Array, sse: jax.Array) -> jax.Array:
    """``1 - sum_k sse_k / sum_k sst_k`` over the dimensions of ``y`` that vary on rows ``w``."""
    wc = w[:, None]
    n = jnp.maximum(w.sum(), 1.0)
    sst = (((y - (wc * y).sum(0) / n) * wc) ** 2).sum(0)
    varies = sst > CONSTANT_TOL * jnp.maximum((y ** 2 * wc).sum(0), 1e-30)
    sst_total = jnp.sum(jnp.where(varies, sst, 0.0))
    sse_total = jnp.sum(jnp.where(varies, sse, 0.0))
    return jnp.where(sst_total > 0, 1.0 - sse_total / jnp.where(sst_total > 0, sst_total, 1.0),
                     0.0)


def linear_r2(x: jax.Array, y: jax.Array, mask: jax.Array, ridge: float = 1e-5) -> jax.Array:
    """Pooled in-sample R^2 of the least-squares fit (with intercept) of ``y [N, K]`` on
    ``x [N, D]``.

    Only the rows where ``mask [N]`` is nonzero count (the others may hold anything, NaN
    included). ``1 - sum_k SSE_k / sum_k SST_k`` over the dimensions of ``y`` that vary over
    those rows; 0 when none does (or K is 0). ``x`` is centred and scaled to unit variance first
    and ``ridge * rows`` added to the diagonal of the normal equations, so constant or collinear
    columns of ``x`` are harmless.
    """
    x, y, w = _clean(x, y, mask)
    sse = (((y - _fit(x, y, w, ridge)(x)) ** 2) * w[:, None]).sum(0)
    return _pooled(y, w, sse)


def heldout_r2(x: jax.Array, y: jax.Array, mask: jax.Array, group: jax.Array, num_groups: int,
               ridge: float = 1e-3) -> jax.Array:
    """Pooled leave-one-group-out R^2 of the ridge fit of ``y [N, K]`` on ``x [N, D]``.

    ``group [N]``: int in ``[0, num_groups)`` (the evaluation episode of each row). The rows of
    group g are predicted by the map fitted on the valid rows of the other groups; the squared
    errors of these predictions (PRESS) replace the SSE of :func:`linear_r2`, whose SST (about
    the mean of all valid rows) and conventions it shares. It can be negative. ``ridge`` is
    larger than :func:`linear_r2`'s because a fit on few episodes is underdetermined.
    """
    x, y, w = _clean(x, y, mask)

    def press(g):
        held = (group == g).astype(jnp.float32) * w
        predict = _fit(x, y, w - held, ridge)
        return (((y - predict(x)) ** 2) * held[:, None]).sum(0)

    sse = jax.vmap(press)(jnp.arange(num_groups)).sum(0)
    return _pooled(y, w, sse)


def _at_step(x: jax.Array, index: jax.Array) -> jax.Array:
    """``x [T, E, ...]`` at step ``index[e]`` of every episode e: ``[E, ...]``."""
    return x[index, jnp.arange(x.shape[1])]


def evaluation_metrics(trace: dict, task_source: str, task_size: int) -> dict:
    """The diagnostics of the module docstring from a rollout's per-step record.

    ``trace``: time-major ``[T, E, ...]`` arrays of :meth:`Trainer.run_episodes`: ``alive``
    (1 where step t is a step of episode e), ``reward`` (received for the action of step t),
    ``reward_pred`` (the reward model's prediction at the posterior of step t), ``task`` (the
    true task vector at step t), and for ``inferred`` ``task_input`` (posterior mean of ``l``)
    and ``task_var`` (its variance).
    """
    alive = trace["alive"]
    # reward[t - 1] arrives with obs[t]: a pair when step t - 1 was a step of the episode
    target = jnp.concatenate([jnp.zeros_like(trace["reward"][:1]), trace["reward"][:-1]])
    pair = jnp.concatenate([jnp.zeros_like(alive[:1]), alive[:-1]]) > 0
    err = jnp.where(pair, (trace["reward_pred"] - target) ** 2, 0.0)
    out = dict(eval_reward_mse=err.sum() / jnp.maximum(pair.sum(), 1))
    if task_source != "inferred":
        return out
    var = trace["task_var"]
    length = jnp.maximum(alive.sum(0).astype(jnp.int32), 1)  # [E] steps of each episode
    for name, index in (("start", jnp.zeros_like(length)), ("mid", (length - 1) // 2),
                        ("end", length - 1)):
        out[f"task_var_{name}"] = jnp.mean(_at_step(var, index))
    if task_size > 0:
        flat = lambda v: v.reshape((-1,) + v.shape[2:])
        x, y, w = flat(trace["task_input"]), flat(trace["task"]), flat(alive)
        episodes = alive.shape[1]
        group = jnp.broadcast_to(jnp.arange(episodes), alive.shape).reshape(-1)
        out["task_r2"] = heldout_r2(x, y, w, group, episodes)
        out["task_r2_in_sample"] = linear_r2(x, y, w)
    return out


def change_steps(task: jax.Array, alive: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(changed [T, E], since [T, E])`` from the task vectors ``task [T, E, K]`` in force at
    each step: ``changed[t]`` where step t and t - 1 are steps of the episode and their task
    vectors differ; ``since[t]`` the agent steps since the newest change at or before t (a large
    number before the episode's first change)."""
    prev_alive = jnp.concatenate([jnp.zeros_like(alive[:1]), alive[:-1]])
    differs = jnp.any(task[1:] != task[:-1], axis=tuple(range(2, task.ndim)))
    differs = jnp.concatenate([jnp.zeros_like(differs[:1]), differs])
    changed = differs & (alive > 0) & (prev_alive > 0)
    never = jnp.iinfo(jnp.int32).max // 2

    def step(since, c):
        since = jnp.where(c, 0, jnp.minimum(since + 1, never))
        return since, since

    _, since = jax.lax.scan(step, jnp.full(changed.shape[1:], never, jnp.int32), changed)
    return changed, since


def change_metrics(trace: dict, action_repeat: int, task_source: str, task_size: int,
                   window: int = CHANGE_WINDOW) -> dict:
    """The after-a-change diagnostics of the module docstring, from :meth:`Trainer.run_episodes`'
    record (``alive``, ``reward``, ``task``; ``task_input`` for HiP-Dreamer). A step is "after a
    change" when it began fewer than ``window`` environment steps after the change: ``since *
    action_repeat < window``. Parts with no step give NaN."""
    alive = trace["alive"]
    changed, since = change_steps(trace["task"], alive)
    valid = alive > 0
    after = valid & (since * action_repeat < window)
    rest = valid & ~after

    def mean(x, m):
        n = m.sum()
        return jnp.where(n > 0, jnp.where(m, x, 0.0).sum() / jnp.maximum(n, 1), jnp.nan)

    reward = trace["reward"]
    out = dict(eval_reward_after_change=mean(reward, after), eval_reward_rest=mean(reward, rest),
               eval_changes=changed.sum() / alive.shape[1])
    if task_source == "inferred" and task_size > 0:
        flat = lambda v: v.reshape((-1,) + v.shape[2:])
        episodes = alive.shape[1]
        group = jnp.broadcast_to(jnp.arange(episodes), alive.shape).reshape(-1)
        x, y = flat(trace["task_input"]), flat(trace["task"])
        for name, part in (("after_change", after), ("rest", rest)):
            w = flat(part.astype(jnp.float32))
            r2 = heldout_r2(x, y, w, group, episodes)
            out[f"task_r2_{name}"] = jnp.where(part.sum() > 0, r2, jnp.nan)
    return out
