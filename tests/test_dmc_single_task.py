"""``studies/dmc_single_task.py``: DreamerV3's published curves read from a scores file, the
IQM at given env steps, the fraction and the wall time, on planted run folders (no training)."""

import gzip
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

STUDIES = Path(__file__).resolve().parents[1] / "studies"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("dmc_single_task", STUDIES / "dmc_single_task.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _scores(path: Path) -> Path:
    runs = [dict(task="dmc_cheetah_run", method="dreamerv3", seed=s, xs=[10000.0, 20000.0, 30000.0],
                 ys=[100.0 + 10 * s, 200.0 + 10 * s, 300.0 + 10 * s]) for s in range(3)]
    runs.append(dict(task="dmc_walker_walk", method="dreamerv3", seed=0, xs=[10000.0], ys=[5.0]))
    with gzip.open(path, "wt") as f:
        json.dump(runs, f)
    return path


def _run(folder: Path, finals: dict[int, list[tuple[int, float]]], seconds: float = 60.0):
    for seed, evals in finals.items():
        d = folder / f"seed_{seed}"
        d.mkdir(parents=True)
        with open(d / "metrics.jsonl", "w") as f:
            for step, ret in evals:
                f.write(json.dumps(dict(env_steps=step, eval_return=ret,
                                        chunk_seconds=seconds)) + "\n")


def test_reference_is_the_mean_over_seeds_between_evaluations(bench, tmp_path):
    xs, ys = bench.load_reference(str(_scores(tmp_path / "s.json.gz")), "dmc_cheetah_run")
    assert ys.shape == (3, 3)
    assert bench.reference_at(xs, ys, 20000) == pytest.approx(210.0)
    assert bench.reference_at(xs, ys, 15000) == pytest.approx(160.0)
    assert np.isnan(bench.reference_at(xs, ys, 5000))
    with pytest.raises(ValueError, match="no runs of task"):
        bench.load_reference(str(tmp_path / "s.json.gz"), "dmc_hopper_hop")


def test_report_table(bench, tmp_path):
    scores = _scores(tmp_path / "s.json.gz")
    out = tmp_path / "out"
    # four seeds reach 20k: IQM of the last evaluation at or before 20k (trimmed mean of 4)
    _run(out / "cheetah_run" / "v3", {s: [(10000, 10.0 * s), (20000, 100.0 + 40 * s)]
                                      for s in range(4)}, seconds=30.0)
    # one seed of two has not reached 20k yet: no score there
    _run(out / "cheetah_run" / "v1_v3tanh",
         {0: [(10000, 50.0), (20000, 60.0)], 1: [(10000, 70.0)]})
    table = bench.report(str(out), ["cheetah_run"], ["v1_v3tanh", "v3"], [10000, 20000],
                         str(scores))
    rows = {line.split("|")[2].strip(): [c.strip() for c in line.split("|")[1:-1]]
            for line in table.splitlines()[2:]}
    v3 = rows["v3"]
    # 10k: finals 0, 10, 20, 30 -> IQM 15; DreamerV3 110; 20k: 100..220 -> IQM 160, ref 210
    assert v3[2:6] == ["4", "15", "110", "0.14"]
    assert v3[6:9] == ["160", "210", "0.76"]
    assert v3[9] == "1 min"  # two chunks of 30 s
    v1 = rows["v1_v3tanh"]
    assert v1[2:4] == ["2", "60"] and v1[6] == "-" and v1[7] == "210" and v1[8] == "-"
    assert (out / "dmc_single_task.png").stat().st_size > 0
    assert (out / "dmc_single_task.md").read_text() == table


def test_bad_names_exit_2(bench, tmp_path, capsys):
    scores = str(_scores(tmp_path / "s.json.gz"))
    with pytest.raises(SystemExit) as e:
        bench.main([str(tmp_path), "--dreamerv3-scores", scores, "--tasks", "cheetah_walk"])
    assert e.value.code == 2 and "--tasks" in capsys.readouterr().err
    assert bench.main([str(tmp_path), "--dreamerv3-scores", str(tmp_path / "none.gz")]) == 2
    assert bench.main([str(tmp_path), "--dreamerv3-scores", scores, "--at", "50k"]) == 2
