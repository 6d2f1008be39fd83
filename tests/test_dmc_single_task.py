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


@pytest.mark.parametrize("parallel", [1, 2])
def test_parallel_runs_every_pair_logs_each_and_passes_sigterm_on(bench, tmp_path, monkeypatch,
                                                                  parallel):
    """``--parallel``: every (task, variant) runs, at most N at once (1: one after another),
    each logging to ``OUT/<task>/<variant>.log``; a failed run's exit code is returned and the
    others still run; a SIGTERM reaches the running runs and starts no new one."""
    import signal
    import sys
    import threading
    import time
    from types import SimpleNamespace

    script = ("import os, sys, time; open(sys.argv[1], 'a').write('start\\n'); "
              "print(sys.argv[2], flush=True); time.sleep(float(sys.argv[3])); "
              "sys.exit(int(sys.argv[4]))")
    plan = {("a", "x"): (0.3, 0), ("a", "y"): (0.3, 3), ("b", "x"): (0.3, 0)}
    monkeypatch.setattr(bench, "run_command", lambda out, task, variant, args: [
        sys.executable, "-c", script, str(tmp_path / "starts"), f"{task}-{variant}",
        *map(str, plan.get((task, variant), (30.0, 0)))])
    args = SimpleNamespace(parallel=parallel)
    assert bench.run_all(str(tmp_path / "o"), list(plan), args) == 3
    for task, variant in plan:
        assert (tmp_path / "o" / task / f"{variant}.log").read_text().strip() == f"{task}-{variant}"
    # long runs, N of them running and the rest waiting: SIGTERM stops the N, no other starts
    long = [("c", "x"), ("c", "y"), ("c", "z")]
    (tmp_path / "starts").unlink()
    timer = threading.Timer(2.0, lambda: signal.raise_signal(signal.SIGTERM))
    old = signal.getsignal(signal.SIGTERM)
    try:
        timer.start()
        t0 = time.monotonic()
        rc = bench.run_all(str(tmp_path / "o"), long, args)
    finally:
        signal.signal(signal.SIGTERM, old)
    assert rc == -signal.SIGTERM and time.monotonic() - t0 < 20
    assert (tmp_path / "starts").read_text().count("start") == parallel
    assert not (tmp_path / "o" / "c" / "z.log").exists()


def _config(folder: Path, train_steps: int):
    folder.mkdir(parents=True, exist_ok=True)
    cfg = dict(train=dict(num_envs=2, train_steps=train_steps, seed_steps=2000),
               env=dict(action_repeat=2))
    (folder / "config.json").write_text(json.dumps(dict(config=cfg)))


def test_cpu_time_report_projects_each_run_and_applies_the_choice_rule(bench, tmp_path):
    scores = _scores(tmp_path / "s.json.gz")  # DreamerV3 mean 210 at 20k env steps
    out, costs = tmp_path / "out", tmp_path / "costs"
    costs.mkdir()
    rows = [dict(variant="v3", update_ms=100.0, collect_ms_per_step=4.0, evaluate_s=2.0),
            dict(variant="v3_len64", update_ms=200.0, collect_ms_per_step=4.0, evaluate_s=2.0)]
    (costs / "cheetah_run.json").write_text(json.dumps(dict(rows=rows)))

    def run(variant, train_steps, returns):  # epochs of 4,000 env steps, each evaluated
        _run(out / "cheetah_run" / variant,
             {s: [(4000 * (i + 1), r + s) for i, r in enumerate(returns)] for s in range(3)})
        _config(out / "cheetah_run" / variant, train_steps)

    run("v3", 25, [10.0, 20.0, 30.0, 40.0, 50.0])
    run("v3_r4", 100, [20.0, 40.0, 60.0, 80.0, 100.0])
    run("v3_r4_len64", 100, [30.0, 60.0, 90.0, 120.0, 150.0])
    # an epoch of v3: 25 x 2 envs updates x 0.1 s + 1,000 agent steps x 4 ms + 2 s = 11 s
    steps, sec = bench.cpu_seconds(bench.plots.find_runs(out / "cheetah_run" / "v3")[0],
                                   rows[0])
    np.testing.assert_allclose(steps, [4000, 8000, 12000, 16000, 20000])
    np.testing.assert_allclose(sec, 11.0 * np.arange(1, 6))
    text = bench.cpu_time_report(str(out), ["cheetah_run"], ["v3", "v3_r4", "v3_r4_len64"],
                                 str(costs), str(scores), step=20000)
    table = {line.split("|")[2].strip(): [c.strip() for c in line.split("|")[1:-1]]
             for line in text.split("\n\n")[0].splitlines()[2:]}
    # v3_r4: epochs of 20 + 4 + 2 = 26 s (130 s to 20k); within v3's 55 s: 2 epochs, at 8k: 41
    assert table["v3_r4"][2:8] == ["2", "101", "0.481", "41", "8000", "0.195"]
    # v3_r4_len64: 40 + 4 + 2 = 46 s an epoch; within 55 s: one, at 4k: 31
    assert table["v3_r4_len64"][5:8] == ["31", "4000", "0.148"]
    assert table["v3"][5:8] == ["51", "20000", "0.243"]
    assert "Choice (the rule fixed in the design): **v3**" in text
    assert (out / "cpu_time.md").read_text() == text


def test_choice_rule_takes_the_cheaper_of_two_within_ten_percent(bench):
    assert bench.choose({"a": 0.50, "b": 0.46, "c": 0.2}, {"a": 9.0, "b": 3.0, "c": 1.0}) == "b"
    assert bench.choose({"a": 0.50, "b": 0.44}, {"a": 9.0, "b": 3.0}) == "a"


RESULTS = Path(__file__).resolve().parents[1] / "results" / "dmc-single-task"


def test_variants_resolve_to_the_configs_their_recorded_runs_hold(bench):
    """Every run folder kept in ``results/dmc-single-task/`` (``<task>/<variant>/config.json``)
    holds the config its variant's overrides give today, so a variant keeps meaning the recipe
    it measured when a bundle changes (``v3`` predates DreamerV3's imagination loss in the
    ``dreamerv3`` bundles and pins the earlier one: without that pin this fails)."""
    from hip_jax import experiments

    records = [p for p in sorted(RESULTS.glob("**/config.json"))
               if p.parent.name in bench.VARIANTS and p.parent.parent.name in bench.TASKS]
    assert {p.parent.name for p in records} >= {"v1_v3tanh", "v3", "v3_r4"}
    for path in records:
        recorded = json.loads(path.read_text())["config"]
        cfg = experiments.build(path.parent.parent.name, "vanilla", "smoke",
                                [*bench.VARIANTS[path.parent.name],
                                 f"train.env_steps={recorded['train']['env_steps']}"])
        assert json.loads(json.dumps(cfg.to_dict())) == recorded, path
