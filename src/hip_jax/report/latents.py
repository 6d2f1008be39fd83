"""2-D t-SNE projections of latent task and latent state trajectories (paper, appendix C.6).

Described in full in ``docs/design.md`` ("Latent-space figures").
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from hip_jax.checks import check_int

__all__ = ["LatentsFileError", "figure_from_runs", "latent_space_figure", "load_latents",
           "plot_latents", "save_latents", "tsne_projection"]

FILE_NAME = "latents.npz"
FILE_FORMAT = 1
# Names of the agents (the paper's) by task source, in panel titles.
AGENT_NAMES = {"inferred": "Task Inference Dreamer", "none": "Vanilla Dreamer",
               "oracle": "Oracle Dreamer"}

# At most this many distinct labels are drawn as categories (legend); more are a colour scale.
MAX_CATEGORIES = 20


def tsne_projection(
    points, perplexity: float = 30.0, seed: int = 0, n_threads: int = 1
) -> np.ndarray:
    """t-SNE of ``points [N, D]`` to ``[N, 2]`` (deterministic for a given ``seed``).

    ``n_threads`` caps scikit-learn's OpenMP threads: on a shared or busy machine its spinning
    threads slow t-SNE down twenty-fold, and one thread keeps the result reproducible.
    """
    x = np.asarray(points, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 2 or x.shape[1] < 1:
        raise ValueError(f"points of shape {x.shape}; allowed: [N, D] with N >= 2, D >= 1")
    if not np.all(np.isfinite(x)):
        raise ValueError("points contain non-finite values")
    if not 0.0 < perplexity < x.shape[0]:
        raise ValueError(
            f"perplexity={perplexity!r}; allowed: 0 < perplexity < N = {x.shape[0]} points"
        )
    check_int("n_threads", n_threads)
    from sklearn.manifold import TSNE  # imported here: the runner imports this module
    from threadpoolctl import threadpool_limits

    tsne = TSNE(n_components=2, perplexity=float(perplexity), init="pca", random_state=seed)
    with threadpool_limits(limits=n_threads):
        return np.asarray(tsne.fit_transform(x), dtype=np.float64)


def _is_categorical(labels: np.ndarray) -> bool:
    return labels.dtype.kind not in "fc" or np.unique(labels).size <= MAX_CATEGORIES


def _scatter(ax, projection, labels, title, legend, categories=None):
    """Scatter coloured by label; ``categories`` fixes the label -> colour map across panels."""
    if categories is not None or _is_categorical(labels):
        categories = np.unique(labels) if categories is None else categories
        for k, value in enumerate(categories):
            sel = labels == value
            if not np.any(sel):
                continue
            ax.scatter(*projection[sel].T, s=6, color=f"C{k % 10}", label=f"{value}", alpha=0.8)
        if legend:
            ax.legend(fontsize="x-small", markerscale=2.0, loc="best", title="task")
        mappable = None
    else:
        mappable = ax.scatter(*projection.T, s=6, c=labels, cmap="viridis", alpha=0.8)
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize="medium")
    return mappable


def _check_labels(projection: np.ndarray, labels) -> np.ndarray:
    p = np.asarray(projection)
    lab = np.asarray(labels).reshape(-1)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"projection of shape {p.shape}; allowed: [N, 2]")
    if lab.shape[0] != p.shape[0]:
        raise ValueError(f"{lab.shape[0]} labels for {p.shape[0]} points; allowed: one per point")
    return lab


def plot_latents(projections, labels, path: str | os.PathLike, title: str | None = None) -> str:
    """Scatter ``projections [N, 2]`` coloured by ``labels [N]`` into the PNG ``path``.

    Labels with at most ``MAX_CATEGORIES`` distinct values (or non-numeric ones) get one colour
    each and a legend; more distinct numeric values (e.g. a continuous task parameter) a colour
    bar.
    """
    from matplotlib.figure import Figure

    lab = _check_labels(projections, labels)
    fig = Figure(figsize=(4.5, 4.0), dpi=120, layout="constrained")
    ax = fig.add_subplot()
    mappable = _scatter(ax, np.asarray(projections), lab, title, legend=True)
    if mappable is not None:
        fig.colorbar(mappable, ax=ax, label="task")
    fig.savefig(path)
    return os.fspath(path)


def _flatten(name: str, x, lead: tuple[int, ...] | None) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim < 2:
        raise ValueError(f"{name} of shape {a.shape}; allowed: [..., D] with leading batch axes")
    if lead is not None and a.shape[:-1] != lead:
        raise ValueError(f"{name} of shape {a.shape}; its leading axes must be {lead}")
    return a.reshape(-1, a.shape[-1])


def _point_labels(labels, lead: tuple[int, ...]) -> np.ndarray:
    """Labels per point: given per point (``lead``) or per trajectory (a prefix of ``lead``)."""
    lab = np.asarray(labels)
    if lab.shape != lead[: lab.ndim]:
        raise ValueError(
            f"labels of shape {lab.shape}; allowed: the leading axes {lead} or a prefix of them"
        )
    return np.broadcast_to(lab.reshape(lab.shape + (1,) * (len(lead) - lab.ndim)), lead).ravel()


def _subsample(n: int, max_points: int | None, rng: np.random.Generator) -> np.ndarray:
    if max_points is None or n <= max_points:
        return np.arange(n)
    return np.sort(rng.choice(n, size=max_points, replace=False))


def latent_space_figure(
    h,
    s,
    l,  # noqa: E741 (the paper's name for the latent task)
    labels,
    path: str | os.PathLike,
    *,
    agent: str = "Task Inference Dreamer",
    others: Mapping[str, tuple] | None = None,
    perplexity: float = 30.0,
    seed: int = 0,
    max_points: int | None = 3000,
    title: str | None = None,
    n_threads: int = 1,
) -> dict[str, np.ndarray]:
    """The appendix-C.6 figure: t-SNE panels of the latent task space and latent state spaces.

    Args:
        h, s: deterministic and stochastic posterior states ``[..., D_h]``, ``[..., D_s]`` with
            the same leading axes (e.g. ``[episodes, T]``); the state is ``concat(h, s)``.
        l: latent task ``[..., D_l]`` with those leading axes, or ``None`` (no task panel).
        labels: task label per point (leading axes) or per trajectory (a prefix, e.g.
            ``[episodes]``).
        path: PNG to write.
        agent: name of the agent of ``h, s, l`` in the panel titles.
        others: more agents' state spaces, ``name -> (h, s, labels)`` (e.g. vanilla, oracle).
        max_points: t-SNE cost grows with N; a panel with more points uses a random subset.
        title: figure title.
        n_threads: OpenMP threads of t-SNE (see :func:`tsne_projection`).

    Returns:
        Panel title -> its projection ``[n, 2]`` (of the subsampled points).
    """
    entries: list[tuple[str, np.ndarray, np.ndarray]] = []
    hs = _flatten("h", h, None)
    lead = np.shape(h)[:-1]
    states = np.concatenate([hs, _flatten("s", s, lead)], axis=-1)
    lab = _point_labels(labels, lead)
    if l is not None:
        entries.append((f"{agent}\nlatent task space", _flatten("l", l, lead), lab))
    entries.append((f"{agent}\nlatent state space", states, lab))
    for name, value in (others or {}).items():
        if not (isinstance(value, Sequence) and len(value) == 3):
            raise ValueError(f"others[{name!r}] must be a tuple (h, s, labels)")
        oh, os_, olab = value
        olead = np.shape(oh)[:-1]
        ostates = np.concatenate([_flatten("h", oh, None), _flatten("s", os_, olead)], axis=-1)
        entries.append((f"{name}\nlatent state space", ostates, _point_labels(olab, olead)))
    if max_points is not None:
        check_int("max_points", max_points, 2, "an integer >= 2 or None")
    for name, points, _ in entries:
        n = points.shape[0] if max_points is None else min(points.shape[0], max_points)
        if not 0.0 < perplexity < n:
            raise ValueError(
                f"perplexity={perplexity!r} for panel {name!r} of {n} points; "
                "allowed: 0 < perplexity < number of points"
            )
    all_labels = np.concatenate([lab for _, _, lab in entries])
    categories = np.unique(all_labels) if _is_categorical(all_labels) else None

    from matplotlib.figure import Figure

    rng = np.random.default_rng(seed)
    fig = Figure(figsize=(3.6 * len(entries), 3.8), dpi=120, layout="constrained")
    axes = fig.subplots(1, len(entries), squeeze=False)[0]
    projections, mappable = {}, None
    for ax, (name, points, point_labels) in zip(axes, entries, strict=True):
        keep = _subsample(points.shape[0], max_points, rng)
        proj = tsne_projection(points[keep], perplexity, seed, n_threads)
        projections[name] = proj
        legend = ax is axes[-1]
        m = _scatter(ax, proj, point_labels[keep], name, legend, categories)
        mappable = m if m is not None else mappable
    if mappable is not None:
        fig.colorbar(mappable, ax=list(axes), label="task")
    if title:
        fig.suptitle(title)
    fig.savefig(path)
    return projections


# ------------------------------------------------------------------------------- run folders
class LatentsFileError(ValueError):
    """A run folder without a readable ``latents.npz``."""


def save_latents(path: str | os.PathLike, record: Mapping[str, np.ndarray], seeds,
                 task_source: str, experiment: str = "", env: str = "",
                 task_names: Sequence[str] | None = None) -> str:
    """Write the latent trajectories of a run into ``path`` (``RUN_DIR/latents.npz``).

    ``record``: :meth:`hip_jax.training.trainer.Trainer.record_latents` of every seed, with a
    leading seed axis ``[S, episodes, steps, ...]``; ``seeds``: the seed ids ``[S]``;
    ``task_names``: the
    skills of a DMC multi-task environment, in task-id order (its task vector is their one-hot).

    The file holds one row per valid step (ordered by seed, episode, step): ``seed``,
    ``episode``, ``step`` (int32), ``h`` ``[N, deter]``, ``s`` ``[N, stoch]`` (the posterior
    state), ``l`` ``[N, dim l]`` (the task input the agent used: the posterior mean of ``l``
    for HiP-Dreamer, the oracle task for the oracle; absent for vanilla), ``task`` ``[N, K]``
    (the true task vector), ``reward`` (arrived with the step's observation; 0 at step 0),
    ``reward_pred``; with ``task_names`` also ``task_id`` (argmax of the one-hot) and
    ``task_names``; and ``task_source``, ``experiment``, ``env``, ``format``.
    """
    valid = np.asarray(record["valid"]) > 0  # [S, E, T]
    seed_idx, episode, step = np.nonzero(valid)
    out = dict(format=np.int32(FILE_FORMAT), task_source=np.str_(task_source),
               experiment=np.str_(experiment), env=np.str_(env),
               seed=np.asarray(seeds, np.int64)[seed_idx].astype(np.int32),
               episode=episode.astype(np.int32), step=step.astype(np.int32))
    for k, v in record.items():
        if k != "valid":
            out[k] = np.asarray(v)[valid].astype(np.float32)
    if task_names:
        if out["task"].shape[-1] != len(task_names):
            raise ValueError(f"{len(task_names)} task names for a task vector of size "
                             f"{out['task'].shape[-1]}")
        out["task_id"] = np.argmax(out["task"], -1).astype(np.int32)
        out["task_names"] = np.asarray(list(task_names), dtype=np.str_)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")  # a killed run leaves no half-written file
    np.savez(tmp, **out)
    os.replace(tmp, path)
    return os.fspath(path)


def load_latents(run_dir: str | os.PathLike) -> dict[str, np.ndarray]:
    """The arrays of ``run_dir/latents.npz`` (or of that file itself); strings as ``str``.

    Raises :class:`LatentsFileError` with a message for a missing folder or file, or a file
    that is not such a record.
    """
    path = Path(run_dir)
    if not path.exists():
        raise LatentsFileError(f"{path} does not exist")
    if path.is_dir():
        path = path / FILE_NAME
        if not path.is_file():
            raise LatentsFileError(
                f"{path.parent} has no {FILE_NAME}: a run writes it when it finishes "
                "(python -m hip_jax.run); is this a finished run folder?")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError) as err:
        raise LatentsFileError(f"{path} is not a readable latents file: {err}") from None
    missing = sorted({"format", "seed", "h", "s", "task", "task_source"} - set(data))
    if missing:
        raise LatentsFileError(f"{path} is not a latents file of hip_jax (missing {missing})")
    for k in ("task_source", "experiment", "env"):
        if k in data:
            data[k] = str(data[k])
    return data


def _labels(data: Mapping[str, np.ndarray]) -> np.ndarray:
    """Per-row colour labels: the skill's name, else the first task entry, else the episode."""
    if "task_id" in data:
        names = data.get("task_names")
        return data["task_id"] if names is None else np.asarray(names)[data["task_id"]]
    if data["task"].shape[-1] > 0:
        return data["task"][:, 0]
    return data["episode"]


def _select(data: Mapping[str, np.ndarray], seed: int | None, where: str) -> dict:
    seeds = np.unique(data["seed"])
    seed = int(seeds[0]) if seed is None else seed
    if seed not in seeds:
        raise LatentsFileError(f"{where} has no seed {seed}: allowed {seeds.tolist()}")
    rows = data["seed"] == seed
    per_row = lambda k, v: np.ndim(v) >= 1 and k != "task_names"
    out = {k: (v[rows] if per_row(k, v) else v) for k, v in data.items()}
    out["seed"] = seed
    if rows.sum() < 2:
        raise LatentsFileError(f"{where}: seed {seed} has {int(rows.sum())} steps: allowed 2 "
                               "or more")
    return out


def figure_from_runs(run_dirs: Sequence[str | os.PathLike], path: str | os.PathLike | None = None,
                     seed: int | None = None, perplexity: float = 30.0,
                     max_points: int | None = 3000, n_threads: int = 1) -> str:
    """Figure 5 of the paper from run folders: the first run's latent task space (HiP-Dreamer
    only) and latent state space, then the latent state space of every other run.

    ``seed``: which seed of each file (default: each file's first); ``path``: the PNG (default
    ``run_dirs[0]/latents.png``). ``perplexity`` is lowered to ``(n - 1) / 3`` for panels of
    ``n <= perplexity`` points (tiny runs). Raises :class:`LatentsFileError`.
    """
    runs = [_select(load_latents(d), seed, os.fspath(d)) for d in run_dirs]
    first = runs[0]
    path = Path(run_dirs[0]) / "latents.png" if path is None else Path(path)
    sizes = [len(r["h"]) if max_points is None else min(len(r["h"]), max_points) for r in runs]
    p = perplexity if perplexity < min(sizes) else (min(sizes) - 1) / 3
    name = lambda r: AGENT_NAMES.get(r["task_source"], r["task_source"])
    others = {}
    for d, r in zip(run_dirs[1:], runs[1:], strict=True):
        key = name(r)
        if key in others or key == name(first):  # two runs of one agent: name the folders
            key = f"{key} ({Path(d).name})"
        others[key] = (r["h"], r["s"], _labels(r))
    l_task = first.get("l") if first["task_source"] == "inferred" else None
    title = f"{first.get('experiment') or first.get('env', '')} (seed {first['seed']})"
    latent_space_figure(first["h"], first["s"], l_task, _labels(first), path, agent=name(first),
                        others=others, perplexity=p, seed=0, max_points=max_points,
                        title=title, n_threads=n_threads)
    return os.fspath(path)
