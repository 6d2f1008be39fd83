"""``benchmarks/peer_dreamerv3.py``: the timed runs (a stand-in process stopped at its deadline),
the peer's rendering replaced inside its process, the rates and the report read back from planted
run folders, and hip_jax's parameter count (shapes only, nothing compiled)."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(scope="module")
def bench():
    sys.path.insert(0, str(BENCH))
    spec = importlib.util.spec_from_file_location("peer_dreamerv3", BENCH / "peer_dreamerv3.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _write(path: Path, records: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in records))


def test_a_timed_run_is_stopped_at_its_deadline_and_its_records_get_times(bench, tmp_path,
                                                                          monkeypatch):
    monkeypatch.setattr(bench, "POLL_S", 0.2)
    rec = tmp_path / "metrics.jsonl"
    script = ("import json, signal, sys, time\n"
              "signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))\n"
              f"f = open({str(rec)!r}, 'a')\n"
              "for i in range(3):\n"
              "    f.write(json.dumps({'step': i}) + '\\n'); f.flush(); time.sleep(0.5)\n"
              "time.sleep(60)\n")
    proc, times = bench.run_timed([sys.executable, "-c", script], str(tmp_path / "out.log"),
                                  str(rec), 3.0, None)
    bench.watch([(proc, times)])
    assert proc.returncode == 143  # stopped by SIGTERM at the deadline, not after 60 s
    assert len(times) == 3 and times == sorted(times) and times[-1] < 10.0
    assert bench.read_jsonl(str(rec)) == [{"step": 0}, {"step": 1}, {"step": 2}]


def test_the_peers_rendering_is_replaced_by_a_black_frame(bench, tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("import sys\nfrom dm_control import suite\n"
                     "env = suite.load('pendulum', 'swingup'); env.reset()\n"
                     "img = env.physics.render(64, 64, camera_id=0)\n"
                     "print(img.shape, img.dtype, int(img.sum()), sys.argv[1:])\n")
    out = subprocess.run([sys.executable, "-c", bench.RENDERLESS, str(probe), "--flag", "1"],
                         capture_output=True, text=True, timeout=300, check=True).stdout
    assert out.strip().splitlines()[-1] == "(64, 64, 3) uint8 0 ['--flag', '1']"


def test_report_reads_planted_runs_back(bench, tmp_path):
    out = tmp_path / "out"
    peer = out / "peer" / "seed_0"
    # peer: 100 env steps at 60 s, 160 at 120 s (1 env step/s), fps/train 1,024 = 1 update/s
    _write(peer / "logdir" / "metrics.jsonl", [
        {"step": 100, "fps/train": 0.0, "train/opt/param_count": 640000.0},
        {"step": 160, "fps/train": 1024.0},
        *[{"step": 160, "episode/score": s} for s in [100.0] * 4 + [3.0] * 15 + [11.0]]])
    (peer / "record_times.json").write_text(json.dumps(dict(times=[60.0, *[120.0] * 21],
                                                            returncode=143)))
    hip = out / "hip_smoke" / "seed_0"
    _write(hip / "run" / "seed_0" / "metrics.jsonl", [
        dict(env_steps=6000, train_return=-5.0, eval_return=1.0, chunk_seconds=150.0),
        dict(env_steps=10000, train_return=20.0, eval_return=30.0, chunk_seconds=40.0)])
    (hip / "record_times.json").write_text(json.dumps(dict(
        times=[150.0, 190.0], returncode=143, params=123456, updates_per_env_step=0.05)))
    assert bench.main([str(out), "--variants", "peer,hip_smoke", "--seeds", "0",
                       "--report-only"]) == 0
    text = (out / "peer.md").read_text()
    # its return: the mean of its latest 16 episodes (one round of its environments), not the
    # latest one (11) nor all 20 (22.8)
    assert "| peer | 0 | 60 | 160 | 1.00 | 1.00 | 640,000 | 3.5 |" in text
    # hip: (10000 - 6000) / 40 s = 100 env steps/s, x 0.05 = 5 updates/s
    assert "| hip_smoke | 0 | 150 | 10,000 | 100.00 | 5.00 | 123,456 | 20.0 |" in text
    assert "| hip_smoke | peer | 100.0x | 5.0x | 20.0 vs 3.5 |" in text
    assert (out / "peer_anytime.png").stat().st_size > 0


def test_hip_facts_count_parameters_and_the_train_ratio(bench):
    smoke = bench.hip_facts("cheetah_run", ())
    matched = bench.hip_facts("cheetah_run", bench.MATCHED)
    assert smoke["updates_per_env_step"] == pytest.approx(25 / 500)
    assert smoke["replayed_per_update"] == 16 * 32
    assert 10_000 < smoke["params"] != matched["params"]


def test_bad_arguments_exit_2(bench, tmp_path):
    for argv in (["--variants", "peer,bogus"], ["--seeds", "a"], ["--minutes", "0"],
                 ["--variants", "peer", "--peer", str(tmp_path)]):
        with pytest.raises(SystemExit) as e:
            bench.main([str(tmp_path / "o"), *argv])
        assert e.value.code == 2
