"""Several devices and processes: the seed mesh, barriers and gathers (the runner's host side).

A run's seeds may lie on a mesh of several devices (:func:`mesh_sharding`), of one host or, after
``jax.distributed.initialize()``, of several; every process then steps the same programs on its
share of the seeds. :func:`to_host` brings every seed's values to every process, behind a
:func:`barrier`.
"""

from __future__ import annotations

import itertools

import jax
import numpy as np

BARRIER_TIMEOUT_S = 3600  # how long a process waits for the others before a gather
_BARRIER_CALLS = itertools.count()


def barrier(name: str, timeout_s: int = BARRIER_TIMEOUT_S) -> None:
    """Wait until every process gets here (the coordination service's barrier, no collective).

    XLA's CPU (gloo) collectives give up after 30 s when one process reaches its first
    collective long before the others, as happens when compile times differ by more than that
    on a busy machine; a barrier in front of each gather makes the skew harmless.
    """
    from jax._src import distributed  # the client jax.distributed.initialize() made

    client = getattr(getattr(distributed, "global_state", None), "client", None)
    if client is not None:  # ids must be unique: every process counts its calls the same way
        client.wait_at_barrier(f"{name}#{next(_BARRIER_CALLS)}", timeout_s * 1000)


def to_host(tree, name: str = "gather"):
    """NumPy values of a (seed-sharded) pytree, every seed, on every process.

    ``name``: what the processes wait for, in a barrier's id (several processes only).
    """
    if jax.process_count() == 1:
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    jax.block_until_ready(tree)  # this process's part is done: the gather itself is quick
    barrier(f"hip_jax/{name}")
    return multihost_utils.process_allgather(tree, tiled=True)


def mesh_sharding(devices, seeds: int):
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    devices = list(devices)
    if seeds % len(devices):
        raise ValueError(f"seeds={seeds} is invalid on {len(devices)} devices: allowed a "
                         f"multiple of {len(devices)}")
    return NamedSharding(Mesh(np.array(devices), ("seed",)), PartitionSpec("seed"))
