"""hip_jax.runs.checkpoint: bit-exact round trips, pruning, survival of a process killed
mid-save, and damaged checkpoints (a truncated file, a missing item, overwritten bytes) detected
and skipped for the one before."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hip_jax.runs.checkpoint import (
    CheckpointCorruptError,
    Checkpointer,
    CorruptCheckpointWarning,
    NoUsableCheckpointError,
)


@flax.struct.dataclass
class Inner:
    w: jax.Array
    key: jax.Array  # typed key
    n_updates: int = 0
    tag: str = flax.struct.field(pytree_node=False, default="inner")


@flax.struct.dataclass
class State:
    params: dict
    inner: Inner
    raw_key: jax.Array  # uint32 raw key
    buffer: np.ndarray
    extras: tuple


def _make_state(seed: int) -> State:
    rng = np.random.default_rng(seed)
    f32 = rng.standard_normal((3, 4)).astype(np.float32)
    f32[0, 0], f32[0, 1], f32[0, 2] = np.nan, -0.0, np.inf
    return State(
        params={
            "f32": jnp.asarray(f32),
            "bf16": jnp.asarray(rng.standard_normal(5), jnp.bfloat16),
            "f16": jnp.asarray(rng.standard_normal((2, 2)), jnp.float16),
            "i8": jnp.asarray(rng.integers(-128, 127, 7), jnp.int8),
            "u32": jnp.asarray(rng.integers(0, 2**32, 3, dtype=np.uint64).astype(np.uint32)),
            "flag": jnp.asarray([True, False, True]),
            "empty": jnp.zeros((0, 3), jnp.float32),
            "none": None,
        },
        inner=Inner(
            w=jnp.asarray(rng.standard_normal((2, 3)), jnp.float32),
            key=jax.random.split(jax.random.key(seed), 4),
            n_updates=seed + 11,
        ),
        raw_key=jax.random.PRNGKey(seed + 1),
        buffer=rng.standard_normal((4, 2)),  # float64 numpy
        extras=(
            np.float32(seed + 0.25),
            seed + 0.5,
            True,
            np.arange(6, dtype=np.uint16).reshape(2, 3),
            jax.random.key(seed, impl="rbg"),
        ),
    )


def _bits(x):
    if jnp.issubdtype(getattr(x, "dtype", np.float32), jax.dtypes.prng_key):
        return ("key", str(jax.random.key_impl(x)), np.asarray(jax.random.key_data(x)).tobytes())
    if isinstance(x, (bool, int, float)):
        return (type(x), x)
    a = np.asarray(x)
    return (
        type(x) if isinstance(x, (np.ndarray, np.generic)) else "jax",
        a.dtype,
        a.shape,
        a.tobytes(),
    )


def _assert_bit_exact(a, b):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb, strict=True):
        assert _bits(x) == _bits(y)


def test_round_trip_bit_exact_concrete_and_abstract_template(tmp_path):
    state = _make_state(3)
    with Checkpointer(tmp_path / "ck", max_to_keep=2) as ck:
        assert ck.latest_step() is None
        ck.save(7, state, {"epoch": 7, "env_steps": np.int64(1400), "ret": np.float32(1.5)})
        ck.wait()
        assert ck.latest_step() == 7
        restored, meta = ck.restore(like=_make_state(0))  # same structure, other values
        _assert_bit_exact(restored, state)
        assert meta == {"epoch": 7, "env_steps": 1400, "ret": 1.5}
        assert isinstance(restored.buffer, np.ndarray) and isinstance(restored.inner.w, jax.Array)
        assert restored.inner.tag == "inner" and restored.inner.n_updates == 14
        # The restored typed keys are usable and give the same draws as the originals.
        assert np.array_equal(
            jax.random.uniform(restored.inner.key[1]), jax.random.uniform(state.inner.key[1])
        )
        # Abstract template (ShapeDtypeStruct leaves, e.g. from jax.eval_shape): JAX leaves back.
        abstract = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype) if isinstance(x, jax.Array) else x,
            _make_state(0),
        )
        restored2, _ = ck.restore(7, like=abstract)
        _assert_bit_exact(restored2, state)


def test_pruning_keeps_last_n_and_template_mismatch_errors(tmp_path):
    tree = {"a": jnp.arange(4.0), "k": jax.random.key(0)}
    ck = Checkpointer(tmp_path / "ck", max_to_keep=2, async_save=False)
    for step in range(5):
        ck.save(step * 10, {"a": tree["a"] + step, "k": jax.random.fold_in(tree["k"], step)})
    assert ck.all_steps() == [30, 40]
    assert sorted(os.listdir(tmp_path / "ck")) == ["30", "40"]
    got, meta = ck.restore(30, like=tree)
    assert meta == {} and np.array_equal(got["a"], np.arange(4.0) + 3)
    with pytest.raises(ValueError, match="step=20"):
        ck.restore(20, like=tree)
    with pytest.raises(ValueError, match=r"\['a'\].*float32\[5\]"):
        ck.restore(like={"a": jnp.zeros(5), "k": tree["k"]})
    with pytest.raises(ValueError, match="leaves"):
        ck.restore(like={"a": tree["a"]})
    with pytest.raises(ValueError, match="rbg"):
        ck.restore(like={"a": tree["a"], "k": jax.random.key(0, impl="rbg")})
    with pytest.raises(ValueError, match="steps increase"):
        ck.save(40, tree)
    with pytest.raises(ValueError, match="max_to_keep=0"):
        Checkpointer(tmp_path / "other", max_to_keep=0)
    with pytest.raises(ValueError, match="JSON"):
        ck.save(50, tree, {"bad": object()})
    with pytest.raises(ValueError, match="unsupported leaf of type str"):
        ck.save(50, {"s": "text"})
    ck.close()


def test_async_save_is_isolated_from_later_changes_and_latest_step_waits_for_it(tmp_path):
    rng = np.random.default_rng(0)
    x0 = rng.standard_normal(4_000_000, np.float32)
    buf0 = rng.standard_normal(2_000_000)
    ck = Checkpointer(tmp_path / "ck", max_to_keep=3, async_save=True)
    ck.save(0, {"x": jnp.asarray(x0), "buf": buf0.copy()})
    ck.wait()
    state = {"x": jnp.asarray(x0 + 1), "buf": buf0 + 1}
    ck.save(1, state)
    latest_while_running = ck.latest_step()
    still_running = "1" not in os.listdir(tmp_path / "ck")
    # The trainer goes on at once: it donates its device arrays and mutates host buffers.
    donate = jax.jit(lambda a: a * 0.0 - 5.0, donate_argnums=0)
    after = donate(state["x"])
    state["buf"][:] = -5.0
    ck.wait()
    assert ck.latest_step() == 1
    # orbax's own list already holds step 1 while it is written; ours must not.
    if still_running:  # almost always: 16 MB are still being written
        assert latest_while_running == 0
    restored, _ = ck.restore(like={"x": after, "buf": state["buf"]})
    assert np.array_equal(np.asarray(restored["x"]), x0 + 1)
    assert np.array_equal(restored["buf"], buf0 + 1)
    ck.close()


_CHILD = textwrap.dedent(
    """
    import sys
    import jax, jax.numpy as jnp, numpy as np
    from hip_jax.runs.checkpoint import Checkpointer

    def make(step):
        rng = np.random.default_rng(step)  # incompressible, so writing takes a while
        return {"big": jnp.asarray(rng.standard_normal(3_000_000, dtype=np.float32)),
                "np": rng.standard_normal(1_000_000), "key": jax.random.key(step)}

    ck = Checkpointer(sys.argv[1], max_to_keep=2)
    step = 0
    while True:
        state = make(step)
        print("start", step, flush=True)
        ck.save(step, state, {"step": step})
        ck.wait()
        print(step, flush=True)
        step += 1
    """
)


def _expected(step):
    rng = np.random.default_rng(step)
    return {
        "big": jnp.asarray(rng.standard_normal(3_000_000, dtype=np.float32)),
        "np": rng.standard_normal(1_000_000),
        "key": jax.random.key(step),
    }


def test_process_killed_mid_save_leaves_previous_checkpoint_restorable(tmp_path):
    """SIGKILL a writer inside a save (once its temporary step folder exists, after a random
    few milliseconds); retry until one kill leaves that folder behind, then check that only
    complete steps are visible and restore exactly. The kill waits for the save to begin, not
    for a fixed time: on a loaded machine building the next state alone can take longer than
    any fixed delay."""
    rnd = random.Random(0)
    mid_save_kills = 0
    for trial in range(10):
        directory = tmp_path / f"ck{trial}"
        proc = subprocess.Popen(
            [sys.executable, "-c", _CHILD, str(directory)],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        completed = []
        try:
            while len(completed) < 2:  # steps 0, 1 done
                line = proc.stdout.readline().split()
                if line and line[0] != "start":
                    completed.append(int(line[0]))
            assert proc.stdout.readline().split() == ["start", "2"]
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not any(
                    "tmp" in n for n in os.listdir(directory)):
                time.sleep(0.001)
            time.sleep(rnd.uniform(0.0, 0.005))
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        completed += [int(line) for line in proc.stdout.read().splitlines()
                      if not line.startswith("start")]
        names = os.listdir(directory)
        if not any("tmp" in n for n in names):
            continue
        mid_save_kills += 1
        # A reader does not clean up; it only sees finalised steps.
        reader = Checkpointer(directory, read_only=True)
        latest = reader.latest_step()
        assert latest is not None and latest >= completed[-1]
        assert f"{latest + 1}" not in names  # the interrupted step is not a finished folder
        template = _expected(0)
        state, meta = reader.restore(like=template)
        assert meta == {"step": latest}
        _assert_bit_exact(state, _expected(latest))
        # A writer reopening the directory removes the leftover and carries on.
        writer = Checkpointer(directory, max_to_keep=2, async_save=False)
        writer.save(latest + 1, _expected(latest + 1), {"step": latest + 1})
        assert not any("tmp" in n for n in os.listdir(directory))
        assert writer.latest_step() == latest + 1
        state, meta = writer.restore(like=template)
        assert meta == {"step": latest + 1}
        _assert_bit_exact(state, _expected(latest + 1))
        break
    assert mid_save_kills >= 1, "no kill landed inside a save; the writer is too fast"


# ------------------------------------------------------------------ damaged checkpoints
def _small(step: int) -> dict:
    rng = np.random.default_rng(step)
    return {"w": jnp.asarray(rng.standard_normal(4000, dtype=np.float32)),
            "buf": rng.standard_normal(300), "key": jax.random.key(step), "n": step}


def _two_steps(directory) -> Checkpointer:
    ck = Checkpointer(directory, max_to_keep=3, async_save=False)
    for step in (1, 2):
        ck.save(step, _small(step), {"step": step})
    return ck


def _largest_file(folder):
    files = [os.path.join(d, f) for d, _, names in os.walk(folder) for f in names]
    return max(files, key=os.path.getsize)


def _falls_back_to_step_1(ck, reason: str):
    with pytest.warns(CorruptCheckpointWarning, match=f"{ck.directory}/2: .*{reason}"):
        step, state, meta, damaged = ck.restore_latest_valid(_small(0))
    assert (step, meta, damaged) == (1, {"step": 1}, [2])
    _assert_bit_exact(state, _small(1))
    with pytest.raises(CheckpointCorruptError):  # asked for directly, step 2 is refused
        ck.restore(2, like=_small(0))


def test_a_truncated_file_falls_back_to_the_previous_checkpoint(tmp_path):
    ck = _two_steps(tmp_path / "ck")
    path = _largest_file(tmp_path / "ck" / "2" / "state")
    os.truncate(path, os.path.getsize(path) // 2)
    _falls_back_to_step_1(ck, "state unreadable")


@pytest.mark.parametrize("item", ["state", "metadata"])
def test_a_missing_item_falls_back_to_the_previous_checkpoint(tmp_path, item):
    ck = _two_steps(tmp_path / "ck")
    shutil.rmtree(tmp_path / "ck" / "2" / item)
    _falls_back_to_step_1(ck, f"{item} unreadable")


@pytest.mark.parametrize("how", ["garbage", "another_step"])
def test_overwritten_bytes_are_caught_by_the_checksums(tmp_path, how):
    """tensorstore decodes both without an error: only the checksums see the wrong values."""
    ck = _two_steps(tmp_path / "ck")
    state = tmp_path / "ck" / "2" / "state"
    if how == "garbage":
        path = _largest_file(state)
        with open(path, "r+b") as f:
            f.seek(os.path.getsize(path) // 2)
            f.write(np.random.default_rng(0).bytes(64))
    else:  # step 1's arrays in place of step 2's: a valid checkpoint with the wrong values
        shutil.rmtree(state)
        shutil.copytree(tmp_path / "ck" / "1" / "state", state)
    _falls_back_to_step_1(ck, r"leaf \['\w+'\] does not match its checksum")
    # and the metadata item is checked too
    meta = tmp_path / "ck" / "1" / "metadata" / "metadata"
    record = json.loads(meta.read_text())
    record["user"]["step"] = 7
    meta.write_text(json.dumps(record))
    with pytest.raises(CheckpointCorruptError, match="metadata does not match its checksum"):
        ck.restore(1, like=_small(0))


def test_no_usable_checkpoint_names_every_step_and_a_damaged_one_can_be_set_aside(tmp_path):
    ck = _two_steps(tmp_path / "ck")
    for step in (1, 2):
        shutil.rmtree(tmp_path / "ck" / str(step) / "state")
    with pytest.warns(CorruptCheckpointWarning):
        with pytest.raises(NoUsableCheckpointError, match=r"ck/2: state.*; .*ck/1: state"):
            ck.restore_latest_valid(_small(0))
    # set aside (kept for inspection), the step can be saved again
    assert ck.set_aside(2).endswith("2.corrupt") and ck.all_steps() == [1]
    ck.save(2, _small(2), {"step": 2})
    state, meta = ck.restore(2, like=_small(0))
    _assert_bit_exact(state, _small(2))
    assert sorted(os.listdir(tmp_path / "ck")) == ["1", "2", "2.corrupt"]
    with pytest.raises(FileNotFoundError):
        Checkpointer(tmp_path / "empty").restore_latest_valid(_small(0))


def test_a_checkpoint_without_checksums_still_restores(tmp_path):
    """Checkpoints written before the checksums existed: no crc32 anywhere in the metadata."""
    ck = _two_steps(tmp_path / "ck")
    meta = tmp_path / "ck" / "2" / "metadata" / "metadata"
    record = json.loads(meta.read_text())
    del record["crc32"]
    for m in record["manifest"]:
        m.pop("crc32", None)
    meta.write_text(json.dumps(record))
    step, state, user, damaged = ck.restore_latest_valid(_small(0))
    assert (step, user, damaged) == (2, {"step": 2}, [])
    _assert_bit_exact(state, _small(2))
