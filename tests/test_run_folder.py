"""hip_jax.run_folder: metrics.jsonl survives a process killed mid-write (the partial
last line is dropped on resume, no record twice) and is rewritten atomically."""

from __future__ import annotations

import json
import os

import pytest

from hip_jax import experiments, run_folder
from hip_jax.runs import extension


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


def test_a_refused_folder_names_what_differs_and_caps_the_list():
    """The message of a run folder that holds another run (``Run._write_config``) lists the
    fields that differ, at most 6 and then how many more."""
    def record(config, seeds=2):
        return dict(config=json.loads(json.dumps(config.to_dict())), seeds=seeds, offset=0)
    hopper = experiments.build("hopper", "hip", "tiny")
    assert extension.differences(record(hopper), record(experiments.apply_overrides(
        hopper, ["agent.pcont=false"]), seeds=3)) == ["agent.pcont: True -> False",
                                                      "seeds: 2 -> 3"]
    other = experiments.build("cheetah_4", "hip", "paper")
    every = extension.differences(record(hopper), record(other))
    capped = extension.differences(record(hopper), record(other), 6)
    assert len(every) > 7 and capped == every[:6] + [f"{len(every) - 6} more"]
    assert extension.differences(record(hopper), record(hopper), 6) == []

