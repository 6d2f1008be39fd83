"""2-D t-SNE projections of latent task and latent state trajectories (paper, appendix C.6).

The paper's appendix "Latent Space Visualizations" (C.6 in its source, label
``appen:latent_state_task_space_visualizations``) records, during evaluation across tasks, the
posterior latent states (deterministic ``h`` and stochastic ``s`` concatenated) and the latent
task ``l`` of the task-inference agent, and projects each with t-SNE (van der Maaten & Hinton,
2008), colouring points by task: side by side, the task-inference Dreamer's latent task space and
latent state space, and the latent state spaces of the vanilla and oracle Dreamers.

- :func:`tsne_projection`: ``[N, D] -> [N, 2]`` with scikit-learn's ``TSNE`` (PCA init).
- :func:`plot_latents`: one scatter plot coloured by label, written to a PNG.
- :func:`latent_space_figure`: the appendix-C.6 row of panels from arrays of ``h``, ``s``, ``l``.

Host-side NumPy only: pass arrays fetched from the device (``jax.device_get``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure
from sklearn.manifold import TSNE
from threadpoolctl import threadpool_limits

__all__ = ["latent_space_figure", "plot_latents", "tsne_projection"]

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
    if isinstance(n_threads, bool) or not isinstance(n_threads, int) or n_threads < 1:
        raise ValueError(f"n_threads={n_threads!r}; allowed: an int >= 1")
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
    if max_points is not None and (isinstance(max_points, bool) or max_points < 2):
        raise ValueError(f"max_points={max_points!r}; allowed: an int >= 2 or None")
    for name, points, _ in entries:
        n = points.shape[0] if max_points is None else min(points.shape[0], max_points)
        if not 0.0 < perplexity < n:
            raise ValueError(
                f"perplexity={perplexity!r} for panel {name!r} of {n} points; "
                "allowed: 0 < perplexity < number of points"
            )
    all_labels = np.concatenate([lab for _, _, lab in entries])
    categories = np.unique(all_labels) if _is_categorical(all_labels) else None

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
