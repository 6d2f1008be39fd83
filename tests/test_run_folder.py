"""hip_jax.training.run_folder: metrics.jsonl survives a process killed mid-write (the partial
last line is dropped on resume, no record twice) and is rewritten atomically."""

from __future__ import annotations

import json
import os

import pytest

from hip_jax.training import run_folder


def _records(epochs):
    return [{"epoch": e, "chunk": (e + 1) // 2, "loss": e * 0.5} for e in epochs]


def test_a_partial_last_line_is_dropped_on_resume_and_no_record_doubles(tmp_path):
    path = tmp_path / "metrics.jsonl"
    run_folder.append_metrics(path, _records([1, 2, 3, 4]))
    with open(path, "a") as f:  # killed mid-write of epoch 5's record
        f.write(json.dumps(_records([5])[0])[:17])
    assert [r["epoch"] for r in run_folder.read_metrics(path)] == [1, 2, 3, 4]
    run_folder.truncate_metrics(path, 2)  # resumed from the checkpoint of epoch 2
    assert path.read_text() == "".join(json.dumps(r) + "\n" for r in _records([1, 2]))
    run_folder.append_metrics(path, _records([3, 4, 5]))
    assert run_folder.read_metrics(path) == _records([1, 2, 3, 4, 5])
    # a record written twice (by an older version) is kept once
    run_folder.append_metrics(path, _records([5]))
    run_folder.truncate_metrics(path, 5)
    assert run_folder.read_metrics(path) == _records([1, 2, 3, 4, 5])
    assert sorted(os.listdir(tmp_path)) == ["metrics.jsonl"]  # no temporary file left


def test_rewrites_are_atomic(tmp_path, monkeypatch):
    path = tmp_path / "metrics.jsonl"
    run_folder.append_metrics(path, _records([1, 2, 3]))
    before = path.read_text()
    mtime = path.stat().st_mtime_ns
    run_folder.truncate_metrics(path, 3)  # nothing to drop: not rewritten
    assert path.stat().st_mtime_ns == mtime

    def crash(*args):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="No space"):
        run_folder.truncate_metrics(path, 1)
    assert path.read_text() == before  # the old file, whole
    assert sorted(os.listdir(tmp_path)) == ["metrics.jsonl"]
    with pytest.raises(OSError):
        run_folder.write_json(tmp_path, run_folder.DONE, {"a": 1})
    assert not (tmp_path / run_folder.DONE).exists()
