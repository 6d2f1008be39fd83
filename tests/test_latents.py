"""hip_jax.latents: t-SNE keeps well-separated task clusters apart; the figures are written."""

from __future__ import annotations

import matplotlib.image
import numpy as np
import pytest

from hip_jax.report import latents


def _knn_accuracy(points: np.ndarray, labels: np.ndarray, k: int = 5) -> float:
    """Leave-one-out k-nearest-neighbour majority vote accuracy."""
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    nearest = np.argsort(d, axis=1)[:, :k]
    votes = labels[nearest]
    predicted = np.array([np.bincount(v).argmax() for v in votes])
    return float(np.mean(predicted == labels))


def _clusters(rng, n_per, dim, n_clusters=3, spread=1.0, distance=12.0):
    centres = distance * np.eye(n_clusters, dim)
    labels = np.repeat(np.arange(n_clusters), n_per)
    return centres[labels] + spread * rng.standard_normal((labels.size, dim)), labels


def test_tsne_keeps_gaussian_clusters_separated():
    rng = np.random.default_rng(0)
    points, labels = _clusters(rng, n_per=50, dim=10)
    proj = latents.tsne_projection(points, perplexity=20, seed=0)
    assert proj.shape == (150, 2) and np.all(np.isfinite(proj))
    assert _knn_accuracy(proj, labels) > 0.9
    # Sanity check of the measure: random labels are not predictable.
    assert _knn_accuracy(proj, rng.permutation(labels)) < 0.6
    assert np.array_equal(proj, latents.tsne_projection(points, perplexity=20, seed=0))


def test_latent_space_figure_and_plot_latents(tmp_path):
    rng = np.random.default_rng(1)
    episodes, T = 6, 20
    task_of_episode = np.array([0, 0, 1, 1, 2, 2])
    # The latent task is nearly constant per task; the states carry the task in h.
    l_centres = 8.0 * np.eye(3, 4)
    task = l_centres[task_of_episode][:, None] + 0.3 * rng.standard_normal((episodes, T, 4))
    h = 6.0 * np.eye(3, 8)[task_of_episode][:, None] + rng.standard_normal((episodes, T, 8))
    s = rng.standard_normal((episodes, T, 3))
    vanilla = (rng.standard_normal((4, T, 8)), rng.standard_normal((4, T, 3)), [0, 1, 2, 0])
    path = tmp_path / "latents.png"
    projections = latents.latent_space_figure(
        h,
        s,
        task,
        task_of_episode,
        path,
        others={"Vanilla Dreamer": vanilla},
        perplexity=15,
        max_points=100,
        title="HalfCheetah: joint perturbation",
    )
    assert list(projections) == [
        "Task Inference Dreamer\nlatent task space",
        "Task Inference Dreamer\nlatent state space",
        "Vanilla Dreamer\nlatent state space",
    ]
    assert [p.shape for p in projections.values()] == [(100, 2), (100, 2), (80, 2)]
    image = matplotlib.image.imread(path)
    assert image.shape[1] > 2.5 * image.shape[0]  # three panels side by side
    assert np.std(image[..., :3]) > 0.05

    # Per-point labels, continuous values -> colour bar; categorical -> legend.
    proj = projections["Task Inference Dreamer\nlatent task space"]
    out = latents.plot_latents(proj, rng.uniform(size=100), tmp_path / "cont.png", title="x")
    assert matplotlib.image.imread(out).shape[0] > 100
    latents.plot_latents(proj, np.arange(100) % 3, tmp_path / "cat.png")
    assert (tmp_path / "cat.png").stat().st_size > 5000


def test_bad_input_raises_value_error(tmp_path):
    x = np.zeros((10, 3))
    with pytest.raises(ValueError, match="perplexity=30"):
        latents.tsne_projection(x)
    with pytest.raises(ValueError, match=r"shape \(10,\)"):
        latents.tsne_projection(np.zeros(10))
    with pytest.raises(ValueError, match="labels"):
        latents.plot_latents(np.zeros((4, 2)), [0, 1], tmp_path / "x.png")
    with pytest.raises(ValueError, match="labels of shape"):
        latents.latent_space_figure(
            np.zeros((2, 5, 3)), np.zeros((2, 5, 2)), None, [0, 1, 2], tmp_path / "y.png"
        )
    with pytest.raises(ValueError, match="leading axes"):
        latents.latent_space_figure(
            np.zeros((2, 5, 3)), np.zeros((2, 4, 2)), None, [0, 1], tmp_path / "y.png"
        )
    with pytest.raises(ValueError, match="perplexity=30.0 for panel"):
        latents.latent_space_figure(
            np.zeros((2, 5, 3)), np.zeros((2, 5, 2)), None, [0, 1], tmp_path / "y.png"
        )
