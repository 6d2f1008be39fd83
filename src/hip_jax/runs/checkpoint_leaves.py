"""How the train state's leaves are stored in a checkpoint (``hip_jax.runs.checkpoint``).

The manifest lists every leaf's key path, kind, shape and dtype (and, once saved, the CRC-32 of
its bytes); :func:`check_template` compares a template's manifest with a saved one, and
:func:`rebuild` turns a restored array back into the template leaf's kind: typed PRNG keys
(stored as their key data) as keys of the template's implementation, JAX arrays on the template's
sharding, NumPy arrays and scalars, Python scalars.
"""

from __future__ import annotations

import json
import zlib
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


def is_key(x: Any) -> bool:
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jnp.issubdtype(dtype, jax.dtypes.prng_key)


def key_impl(x: Any) -> Any:
    """The PRNG implementation of a typed key array or of its ``ShapeDtypeStruct``
    (``jax.random.key_impl``; its ``str`` is the name, e.g. ``threefry2x32``)."""
    found = []

    def probe(k):
        found.append(jax.random.key_impl(k))
        return k

    jax.eval_shape(probe, jax.ShapeDtypeStruct(x.shape, x.dtype))
    return found[0]


def kind(x: Any) -> str:
    """How a leaf is rebuilt on restore: key:<impl>, jax, numpy, npscalar, or py:<type>."""
    if is_key(x):
        return f"key:{key_impl(x)}"
    if isinstance(x, (jax.Array, jax.ShapeDtypeStruct)):
        return "jax"
    if isinstance(x, np.ndarray):
        return "numpy"
    if isinstance(x, np.generic):
        return "npscalar"
    if isinstance(x, (bool, int, float)):
        return "py:" + type(x).__name__
    raise ValueError(
        f"unsupported leaf of type {type(x).__name__}; allowed: jax.Array (incl. typed PRNG keys), "
        "jax.ShapeDtypeStruct (templates only), numpy.ndarray, numpy scalars, bool, int, float"
    )


def spec(x: Any) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype of the stored array of a leaf (key data for typed keys)."""
    if is_key(x):
        x = jax.eval_shape(jax.random.key_data, jax.ShapeDtypeStruct(x.shape, x.dtype))
    elif not isinstance(x, (jax.Array, jax.ShapeDtypeStruct, np.ndarray)):
        x = np.asarray(x)
    return tuple(int(d) for d in x.shape), np.dtype(x.dtype)


def manifest(tree: Any) -> list[dict]:
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    out = []
    for path, leaf in leaves:
        how = kind(leaf)
        shape, dtype = spec(leaf)
        out.append(
            {
                "path": jax.tree_util.keystr(path),
                "kind": how,
                "shape": list(shape),
                "dtype": str(dtype),
            }
        )
    return out


def stored(leaf: Any) -> Any:
    """The array orbax writes for a leaf. Before an asynchronous ``save`` returns, orbax copies
    JAX arrays off the device and deep-copies NumPy arrays (its ``NumpyHandler`` default), so the
    caller may donate or mutate them afterwards (tested)."""
    if is_key(leaf):
        return jax.random.key_data(leaf)
    if isinstance(leaf, (jax.Array, np.ndarray)):
        return leaf
    return np.asarray(leaf)


def crc(value: Any) -> int | None:
    """CRC-32 of the bytes of a stored array (None for an array no process sees whole)."""
    if isinstance(value, jax.Array) and not value.is_fully_addressable:
        return None
    array = np.ascontiguousarray(np.asarray(value)).reshape(-1)
    return zlib.crc32(array.view(np.uint8))


def json_crc(content: Any) -> int:
    return zlib.crc32(json.dumps(content, sort_keys=True).encode())


def json_default(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"{type(x).__name__} is not JSON serialisable")


def device_sharding(leaf: Any) -> jax.sharding.Sharding:
    sharding = getattr(leaf, "sharding", None)
    return sharding if sharding is not None else jax.sharding.SingleDeviceSharding(jax.devices()[0])


def check_template(have: list[dict], saved: list[dict], step: int) -> None:
    if len(have) != len(saved):
        raise ValueError(
            f"template has {len(have)} leaves, checkpoint step {step} has {len(saved)}; "
            f"template paths {[m['path'] for m in have][:8]}..., "
            f"saved paths {[m['path'] for m in saved][:8]}..."
        )
    for h, s in zip(have, saved, strict=True):
        if h["path"] != s["path"]:
            raise ValueError(f"template leaf {h['path']} where checkpoint has {s['path']}")
        both_keys = h["kind"].startswith("key:") and s["kind"].startswith("key:")
        if both_keys and h["kind"] != s["kind"]:
            raise ValueError(f"leaf {h['path']}: template {h['kind']}, checkpoint {s['kind']}")
        if list(h["shape"]) != list(s["shape"]) or h["dtype"] != s["dtype"]:
            raise ValueError(
                f"leaf {h['path']}: template {h['dtype']}{list(h['shape'])}, "
                f"checkpoint {s['dtype']}{list(s['shape'])}"
            )


def rebuild(template: Any, value: Any) -> Any:
    """One restored leaf as the template leaf's kind."""
    shape, dtype = spec(template)
    if value is None:  # zero-size leaf, never written
        value = np.zeros(shape, dtype)
    if is_key(template):
        data = jax.device_put(value, device_sharding(template))
        return jax.random.wrap_key_data(data, impl=key_impl(template))
    if isinstance(template, (jax.Array, jax.ShapeDtypeStruct)):
        return jax.device_put(value, device_sharding(template))
    if isinstance(template, np.ndarray):
        return np.array(value, dtype=dtype, copy=True)
    if isinstance(template, np.generic):
        return template.dtype.type(np.asarray(value).item())
    return type(template)(np.asarray(value).item())
