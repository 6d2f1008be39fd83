"""The host side of a run's log: what the runner writes per chunk (``metrics.jsonl`` records,
TensorBoard scalars, the progress bar), the per-task-level evaluation and the spread over the
evaluation episodes, and the check for non-finite metrics. Host-side NumPy only."""

from __future__ import annotations

import numpy as np

from hip_jax import run_folder


def first_nonfinite(epoch_metrics: dict, first_epoch: int) -> str | None:
    """A message naming the first non-finite quantity (by epoch, then seed), or None."""
    names = sorted(epoch_metrics)
    values = {k: np.asarray(epoch_metrics[k]) for k in names}  # [S, K]
    seeds, epochs = values[names[0]].shape[:2]
    for e in range(epochs):
        for s in range(seeds):
            if "params_finite" in values and values["params_finite"][s, e] < 1:
                return (f"non-finite parameter (world model, actor or critic) at epoch "
                        f"{first_epoch + e + 1}, seed {s}")
            for k in names:
                if not np.isfinite(values[k][s, e]):
                    return f"non-finite {k} at epoch {first_epoch + e + 1}, seed {s}"
    return None


def log_chunk(c: int, per_chunk: int, epochs: dict, evaluation: dict, seed_dirs, writers,
              seconds: float) -> None:
    """Append chunk ``c``'s records to every seed's ``metrics.jsonl`` (and TensorBoard): one
    per epoch, the evaluation (and ``chunk_seconds``) in the chunk's last one."""
    k_epochs = next(iter(epochs.values())).shape[1]  # fewer in a last, partial chunk
    for s, d in enumerate(seed_dirs):
        records = []
        for e in range(k_epochs):
            epoch = c * per_chunk + e + 1
            rec = {"epoch": epoch, "chunk": c + 1}
            rec.update({k: _py(v[s, e]) for k, v in epochs.items()})
            if rec.get("train_episodes") == 0:  # no episode ended in this epoch
                rec["train_return"] = rec["episode_length"] = None
            last = e == k_epochs - 1
            for k, v in evaluation.items():  # the evaluation in the chunk's last record
                rec[k] = _py(v[s]) if last else None
            if last:
                rec["chunk_seconds"] = seconds
            records.append(rec)
            if writers:
                step = int(rec["env_steps"])
                for k, v in rec.items():
                    if isinstance(v, float):
                        writers[s].add_scalar(k, v, step)
        run_folder.append_metrics(d / run_folder.METRICS, records)
    for w in writers:
        w.flush()


def episode_spread_metrics(episodes: dict) -> dict[str, np.ndarray]:
    """The spread of a seed's evaluation returns over its episodes: ``eval_return_median`` and
    ``eval_return_min`` ``[S]``. The median tells a policy that lost its gait (every episode
    low) from one episode that failed (the mean drops, the median does not), which four
    episodes' mean could not tell apart in results/behavior-search/, stage 5."""
    returns = np.asarray(episodes["returns"], np.float64)  # [S, E]
    return {"eval_return_median": np.median(returns, axis=1),
            "eval_return_min": returns.min(axis=1)}


def task_level_metrics(env, episodes: dict) -> dict[str, np.ndarray]:
    """The evaluation per task level: ``eval_return[LABEL]``, ``eval_return_still[LABEL]`` and
    ``eval_action_abs[LABEL]`` ``[S]`` (the mean over the seed's evaluation episodes of that
    level; NaN where a seed played none), ``LABEL`` being ``env.task_label`` of the episode's
    task vector (``target_velocity=2``, a DMC skill), in the order the levels first appear;
    empty where the environment has no task levels."""
    tasks = np.asarray(episodes["task"])  # [S, E, K]
    if tasks.ndim != 3:
        return {}
    labels = [[env.task_label(t) for t in seed] for seed in tasks]
    if any(label is None for seed in labels for label in seed):
        return {}
    order = list(dict.fromkeys(label for seed in labels for label in seed))
    out = {}
    for key, name in (("returns", "eval_return"), ("still", "eval_return_still"),
                      ("action_abs", "eval_action_abs")):
        values = np.asarray(episodes[key], np.float64)  # [S, E]
        for label in order:
            sel = np.array([[lab == label for lab in seed] for seed in labels])
            count = sel.sum(1)
            total = np.where(sel, values, 0.0).sum(1)
            out[f"{name}[{label}]"] = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return out


def _py(x):
    x = np.asarray(x)
    return int(x) if np.issubdtype(x.dtype, np.integer) else float(x)


def close_quietly(ckpt, bar, writers, quiet: bool = True) -> None:
    """Close the checkpointer (waiting for its saves), the progress bar and the TensorBoard
    writers, each even if another fails; then raise the first error unless ``quiet`` (an error
    is on its way already: theirs are dropped)."""
    first = None
    for close in [ckpt.close, *([bar.close] if bar is not None else []),
                  *(w.close for w in writers)]:
        try:
            close()
        except Exception as err:
            first = first or err
    if first is not None and not quiet:
        raise first


def tensorboard(seed_dirs):
    try:
        from tensorboardX import SummaryWriter
    except ImportError:  # optional at run time
        return []
    return [SummaryWriter(str(d / "tb")) for d in seed_dirs]


def progress(enabled: bool, total: int, initial: int, desc: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="step", unit_scale=True,
                dynamic_ncols=True, smoothing=0.3)
