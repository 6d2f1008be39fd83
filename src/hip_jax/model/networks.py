"""Building blocks: MLPs, the heads of Dreamer v1, the diagonal Gaussian, gradient clipping,
and an orthogonal initialiser without LAPACK (for the GRU).

Described in full in ``docs/design.md`` ("Networks").
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from hip_jax.model import action_dist, heads

LOG_2PI = math.log(2.0 * math.pi)

COMPUTE_DTYPES = {"float32": None, "bfloat16": jnp.bfloat16}


def compute_dtype(name: str):
    """The flax ``dtype`` of an ``AgentConfig.compute_dtype``: ``None`` (flax's default,
    float32 here) for ``"float32"``, ``jnp.bfloat16`` for ``"bfloat16"``."""
    return COMPUTE_DTYPES[name]


def dense(features: int, dtype=None, **kwargs) -> nn.Dense:
    """``nn.Dense`` computing in ``dtype`` with float32 parameters (``None``: flax's default)."""
    if dtype is None:
        return nn.Dense(features, **kwargs)
    return nn.Dense(features, dtype=dtype, param_dtype=jnp.float32, **kwargs)


NORM_EPS = 1e-4  # DreamerV3 embodied/jax/nets.py Norm.eps
ACTIVATION_FNS = {"elu": nn.elu, "silu": nn.silu}


def norm_layer(norm: str, dtype=None, name: str | None = None) -> nn.Module:
    """A LayerNorm (``"layer"``) or RMSNorm (``"rms"``) with learned scale (and shift), its
    statistics in float32 (DreamerV3 ``nets.Norm``, eps 1e-4)."""
    layer = {"layer": nn.LayerNorm, "rms": nn.RMSNorm}[norm]
    if dtype is None:
        return layer(epsilon=NORM_EPS, name=name)
    return layer(epsilon=NORM_EPS, dtype=dtype, param_dtype=jnp.float32, name=name)


def hidden(x: jax.Array, units: int, dtype=None, norm: str = "none", act: str = "elu",
           name: str | None = None) -> jax.Array:
    """One hidden layer: dense, ``norm`` (none: skipped), ``act`` (Dreamer v1: ``elu(dense(x))``).
    Call it inside a compact method: its layers become submodules of the caller; ``name``
    names the dense layer (and ``name + "_norm"`` its norm), ``None`` leaves it to flax."""
    x = dense(units, dtype, name=name)(x)
    if norm != "none":
        x = norm_layer(norm, dtype, None if name is None else name + "_norm")(x)
    return ACTIVATION_FNS[act](x)


def to_float32(x: jax.Array, dtype=None) -> jax.Array:
    """``x`` cast to float32 after a layer computing in ``dtype`` (unchanged for ``None``)."""
    return x if dtype is None else x.astype(jnp.float32)


def concat_task(x: jax.Array, task: jax.Array | None) -> jax.Array:
    """``x`` with the task input appended on the last axis (unchanged when there is none).

    ``task`` is ``None`` or has zero size on its last axis for ``task_source="none"``: the
    networks then have no task input at all (their first kernels are narrower).
    """
    if task is None or task.shape[-1] == 0:
        return x
    task = jnp.broadcast_to(task, x.shape[:-1] + task.shape[-1:])
    return jnp.concatenate([x, task], -1)


class MLP(nn.Module):
    """``layers`` hidden layers of ``units`` (:func:`hidden`: Dense + ELU by default; Dense +
    ``norm`` + ``act``), then a linear layer of ``out`` (if given; its kernel starts at zero
    with ``out_zero``, DreamerV3's ``outscale: 0.0``).

    ``dtype``: the compute dtype of the layers (``None``: float32). The ``out`` layer's result
    is cast back to float32 (it feeds a distribution or a loss); without ``out`` the features
    stay in ``dtype`` (the observation embedding, consumed by more dense layers).
    """

    layers: int
    units: int
    out: int | None = None
    dtype: Any = None
    norm: str = "none"
    act: str = "elu"
    out_zero: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for _ in range(self.layers):
            x = hidden(x, self.units, self.dtype, self.norm, self.act)
        if self.out is not None:
            init = dict(kernel_init=nn.initializers.zeros) if self.out_zero else {}
            x = to_float32(dense(self.out, self.dtype, **init)(x), self.dtype)
        return x


class Actor(nn.Module):
    """The action model pi(a | s, l) (section 3.3): an MLP whose two outputs per action
    dimension parameterise ``dist`` (:mod:`hip_jax.model.action_dist`; Dreamer v1's
    tanh-transformed diagonal Normal by default).

    Returns that distribution's ``(mean, std)``: for the tanh-Normal the pre-tanh
    ``mean = mean_scale * tanh(x / mean_scale)`` and ``std = softplus(y + raw_init_std) +
    min_std`` where ``softplus(raw_init_std) = init_std``.
    """

    action_size: int
    layers: int
    units: int
    init_std: float = 5.0
    mean_scale: float = 5.0
    min_std: float = 1e-4
    dtype: Any = None  # compute dtype of the MLP; mean and std are float32
    dist: str = "tanh_normal"
    norm: str = "none"
    act: str = "elu"

    @nn.compact
    def __call__(self, feat: jax.Array, task: jax.Array | None) -> tuple[jax.Array, jax.Array]:
        x = MLP(self.layers, self.units, 2 * self.action_size, self.dtype, self.norm, self.act)(
            concat_task(feat, task))
        mean, raw_std = jnp.split(x, 2, -1)
        return action_dist.parameters(self.dist, mean, raw_std, self.init_std,
                                      self.mean_scale, self.min_std)


class ScalarHead(nn.Module):
    """A scalar prediction from an MLP: reward model q(r | s, l), critic v(s, l), continuation.

    ``dist`` (:mod:`hip_jax.model.heads`): ``"normal"`` (one linear output, squeezed: Dreamer
    v1) or ``"symexp_twohot"`` (``bins`` logits, decoded to their expected value). ``__call__``
    gives the prediction, :meth:`raw` the output layer (what the loss reads); ``zero_init``
    starts the output layer at zero.
    """

    layers: int
    units: int
    dtype: Any = None  # compute dtype of the MLP; the output is float32
    norm: str = "none"
    act: str = "elu"
    dist: str = "normal"
    bins: int = 255
    zero_init: bool = False

    @nn.compact
    def raw(self, feat: jax.Array, task: jax.Array | None) -> jax.Array:
        """The output layer ``[..., 1]`` (``"normal"``) or ``[..., bins]`` (two-hot logits)."""
        out = heads.scalar_outputs(self.dist, self.bins)
        return MLP(self.layers, self.units, out, self.dtype, self.norm, self.act,
                   self.zero_init)(concat_task(feat, task))

    def __call__(self, feat: jax.Array, task: jax.Array | None) -> jax.Array:
        return heads.scalar_mean(self.dist, self.raw(feat, task))


# ----------------------------------------------------------------------------------------------
# Orthogonal initialisation (the GRU's recurrent kernels, as Keras and Flax initialise them).


def _gram_schmidt(z: jax.Array) -> jax.Array:
    """The Q of ``z = QR`` with ``diag(R) > 0`` (``z``: tall, full column rank).

    Classical Gram-Schmidt with one re-orthogonalisation pass ("twice is enough"), one column at
    a time in a ``fori_loop``: orthogonal to float precision, and unique, so it equals
    Householder QR's Q with the signs that make ``diag(R)`` positive.
    """
    n, k = z.shape

    def column(j, q):
        v = z[:, j]
        for _ in range(2):  # q's columns j.. are still zero: they project nothing away
            v = v - q @ (q.T @ v)
        return q.at[:, j].set(v / jnp.linalg.norm(v))

    return jax.lax.fori_loop(0, k, column, jnp.zeros((n, k), z.dtype))


def orthogonal(scale: float = 1.0, column_axis: int = -1):
    """``jax.nn.initializers.orthogonal`` computed without a LAPACK QR.

    Same draw (``jax.random.orthogonal``: a Gaussian matrix made orthogonal, Haar-distributed), same
    values to float precision, but the QR is Gram-Schmidt in plain XLA ops. Why: on CPU, jaxlib
    runs a batched LAPACK call (``vmap`` over seeds) across the intra-op thread pool and waits for
    it there; the GRU's three recurrent kernels are initialised by three independent QRs, and on
    2 cores two of them could hold both pool threads, each waiting for work queued behind the
    other: the trainer's first call then hung forever (NOTES.md, "The CPU hang").
    """

    def init(key: jax.Array, shape, dtype=jnp.float32) -> jax.Array:
        if len(shape) < 2:
            raise ValueError(f"orthogonal initialiser: shape {shape} has fewer than 2 axes")
        n_cols = shape[column_axis]
        n_rows = math.prod(shape) // n_cols
        z = jax.random.normal(key, (max(n_rows, n_cols), min(n_rows, n_cols)), dtype)
        q = _gram_schmidt(z)
        if n_rows < n_cols:
            q = q.T
        rest = tuple(d for i, d in enumerate(shape) if i != column_axis % len(shape))
        q = jnp.moveaxis(jnp.reshape(q, rest + (n_cols,)), -1, column_axis)
        return jnp.asarray(scale, dtype) * q

    return init


# ----------------------------------------------------------------------------------------------
# Distributions.


class Gaussian(NamedTuple):
    """A diagonal Gaussian, parameterised by mean and standard deviation (same shapes)."""

    mean: jax.Array
    std: jax.Array


def gaussian_sample(key: jax.Array, dist: Gaussian) -> jax.Array:
    """A reparameterised sample ``mean + std * eps``."""
    return dist.mean + dist.std * jax.random.normal(key, dist.mean.shape, dist.mean.dtype)


def gaussian_log_prob(x: jax.Array, dist: Gaussian) -> jax.Array:
    """log N(x | mean, diag(std^2)), summed over the last axis."""
    z = (x - dist.mean) / dist.std
    return jnp.sum(-0.5 * z**2 - jnp.log(dist.std) - 0.5 * LOG_2PI, -1)


def gaussian_kl(p: Gaussian, q: Gaussian) -> jax.Array:
    """KL(p || q) of two diagonal Gaussians in closed form, summed over the last axis."""
    var_ratio = (p.std / q.std) ** 2
    t = ((p.mean - q.mean) / q.std) ** 2
    return jnp.sum(0.5 * (var_ratio + t - 1.0 - jnp.log(var_ratio)), -1)


def gaussian_entropy(dist: Gaussian) -> jax.Array:
    """Differential entropy, summed over the last axis."""
    return jnp.sum(0.5 * (1.0 + LOG_2PI) + jnp.log(dist.std), -1)


def unit_gaussian_log_prob(x: jax.Array, mean: jax.Array, event_dims: int = 1) -> jax.Array:
    """log N(x | mean, I) summed over the last ``event_dims`` axes (Dreamer's decoder heads)."""
    lp = -0.5 * (x - mean) ** 2 - 0.5 * LOG_2PI
    return jnp.sum(lp, axis=tuple(range(-event_dims, 0))) if event_dims else lp


# ----------------------------------------------------------------------------------------------
# Gradient clipping.


def global_norm(tree) -> jax.Array:
    """The global L2 norm of a pytree, as ``sqrt(sum of vdot(x, x) over leaves)``.

    Written out, with :func:`clip_by_global_norm`, rather than taken from optax: an earlier
    version of this project saw ``optax.clip_by_global_norm`` fail to compile on the full update
    on a GPU (not re-checked with the pinned JAX; ``tests/test_networks.py`` checks that both
    give optax's numbers).
    """
    leaves = jax.tree_util.tree_leaves(tree)
    if not leaves:
        return jnp.zeros((), jnp.float32)
    total = sum(jnp.vdot(x, x).real.astype(jnp.float32) for x in leaves)
    return jnp.sqrt(total)


def clip_by_global_norm(max_norm: float) -> optax.GradientTransformation:
    """Scale updates by ``min(1, max_norm / global_norm)``: ``optax.clip_by_global_norm``'s rule."""

    def init_fn(params):
        del params
        return optax.EmptyState()

    def update_fn(updates, state, params=None):
        del params
        norm = global_norm(updates)
        scale = jnp.where(norm < max_norm, 1.0, max_norm / jnp.maximum(norm, 1e-30))
        updates = jax.tree_util.tree_map(lambda g: (g * scale).astype(g.dtype), updates)
        return updates, state

    return optax.GradientTransformation(init_fn, update_fn)


def make_optimizer(lr: float, clip: float, eps: float) -> optax.GradientTransformation:
    """Dreamer's optimiser: global-norm clipping, then Adam."""
    return optax.chain(clip_by_global_norm(clip), optax.adam(lr, eps=eps))
