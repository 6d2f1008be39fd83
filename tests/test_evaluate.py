"""``python -m hip_jax.evaluate``: a trained agent on tasks of one's choosing. Bad input (and
``--video`` without an OpenGL backend, simulated) exits with code 2 before anything compiles; a
target-velocity grid puts every commanded target in force (standing still scores -|target| per
environment step on it), writes the table and the task-response picture, and renders its clips
(this machine's kind has EGL: MuJoCo's renderer works headless). The fixed set's returns against
the run's own log are checked in ``tests/test_runner.py`` (its finished runs)."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

from hip_jax import experiments
from hip_jax.cli import evaluate
from hip_jax.envs import locomotion
from hip_jax.runs.runner import Run
from hip_jax.training.evaluation import Tasks, parse_tasks

PAIR = "halfcheetah_target_velocity_pair_inter"
SEEDS = 2


@pytest.fixture(scope="module")
def pair_run(tmp_path_factory):
    """One chunk of a tiny HiP-Dreamer run on the pair entry: a checkpoint, no done.json."""
    folder = tmp_path_factory.mktemp("pair_hip")
    Run(experiments.build(PAIR, "hip", "tiny"), SEEDS, folder, progress=False).execute(
        max_chunks=1)
    return folder


def test_tasks_are_parsed_against_the_environment():
    env = locomotion.make("halfcheetah", ("target_velocity", "actuator"), "inter")
    assert parse_tasks(None, env) == Tasks() == parse_tasks("fixed", env)
    assert parse_tasks("target_velocity=-2:2:5", env).values == (-2.0, -1.0, 0.0, 1.0, 2.0)
    assert parse_tasks("target_velocity=3", env).values == (3.0,)  # outside the range: allowed
    assert parse_tasks("actuator=0,5", env).label(1) == "actuator=5"
    for bad, needle in [("mass=1:2:3", "'mass' is invalid"),
                        ("target_velocity=1:x:3", "low:high:n"),
                        ("target_velocity=0:1:0", "n >= 1"), ("actuator=6", "0..5"),
                        ("target_velocity", "family=low:high:n"),
                        ("target_velocity=nan", "finite")]:
        with pytest.raises(ValueError, match=needle):
            parse_tasks(bad, env)


def _forbid_compiling(monkeypatch):
    def forbidden(*a, **k):
        raise AssertionError("something was evaluated before the input was rejected")

    monkeypatch.setattr(evaluate, "evaluate", forbidden)


@pytest.mark.parametrize("case, needle", [
    ("missing", "is not a folder"), ("empty", "neither a run folder"),
    ("no_checkpoint", "has no checkpoint"), ("family", "family 'wind' is invalid"),
    ("range", "target_velocity=low:high:n"), ("seeds", "--seeds '7'"),
    ("episodes", "--episodes=0")])
def test_bad_input_exits_2_before_compiling(case, needle, pair_run, tmp_path, capsys,
                                            monkeypatch):
    _forbid_compiling(monkeypatch)
    folder, extra = pair_run, []
    if case == "missing":
        folder = tmp_path / "nothing"
    elif case == "empty":
        folder = tmp_path
    elif case == "no_checkpoint":
        folder = tmp_path / "copy"
        folder.mkdir()
        (folder / "config.json").write_text((pair_run / "config.json").read_text())
    extra = {"family": ["--tasks", "wind=0:1:2"], "range": ["--tasks", "target_velocity=0:2"],
             "seeds": ["--seeds", "7"], "episodes": ["--episodes", "0"]}.get(case, [])
    assert evaluate.main([str(folder), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and needle in err and "Traceback" not in err, err


def test_a_target_velocity_grid_puts_each_target_in_force_and_renders(pair_run, tmp_path,
                                                                      capsys):
    out = tmp_path / "eval"
    assert evaluate.main([str(pair_run), "--tasks", "target_velocity=0:3:4", "--episodes", "2",
                          "--out", str(out), "--video"]) == 0
    assert "keys folded from the checkpoint" in capsys.readouterr().out
    with open(out / "evaluation.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == SEEDS * 4 * 2
    commanded = np.asarray([float(r["commanded"]) for r in rows])
    np.testing.assert_array_equal(commanded[:8], np.repeat([0.0, 1.0, 2.0, 3.0], 2))
    # standing still on those episodes: about -|target| per env step of the 40 (no control cost)
    still = np.asarray([float(r["still"]) for r in rows])
    np.testing.assert_allclose(still, -40.0 * commanded, atol=4.0)
    for r in rows:
        assert r["task"] == f"target_velocity={float(r['commanded']):g}"
        assert np.isfinite(float(r["velocity"])) and np.isfinite(float(r["returns"]))
        assert len(r["latent"].split()) == experiments.build(PAIR, "hip", "tiny").agent.\
            latent_task_size  # HiP-Dreamer's posterior mean of l
        assert float(r["return_minus_still"]) == pytest.approx(
            float(r["returns"]) - float(r["still"]))
    table = (out / "evaluation.md").read_text()
    assert table.count("| hip | target_velocity=") == 4 and "x-velocity" in table
    assert (out / "task_response.png").stat().st_size > 10_000
    assert json.loads((pair_run / "config.json").read_text())  # the run folder is untouched
    # the videos: one clip per task (the first seed's first episode) and the side-by-side one,
    # 20 frames (agent steps) of 240 x 320, moving
    import imageio.v2 as imageio

    videos = out / "videos"
    names = sorted(p.name for p in videos.iterdir())
    assert names == sorted(f"{n}.{ext}" for ext in ("mp4", "gif") for n in (
        "hip_target_velocity0", "hip_target_velocity1", "hip_target_velocity2",
        "hip_target_velocity3", "side_by_side"))
    clip = np.stack(imageio.mimread(videos / "hip_target_velocity2.mp4", memtest=False))
    assert clip.shape == (20, 240, 320, 3)
    assert clip[:, 20:].std() > 5.0  # not a constant picture
    assert np.abs(clip[-1, 20:].astype(float) - clip[0, 20:]).mean() > 0.1  # the scene moves
    side = np.stack(imageio.mimread(videos / "side_by_side.mp4", memtest=False))
    assert side.shape == (20, 240, 4 * 320, 3)
    assert np.stack(imageio.mimread(videos / "side_by_side.gif")).shape[:3] == (20, 120, 640)


def test_video_without_an_opengl_backend_exits_2(pair_run, tmp_path, capsys, monkeypatch):
    import mujoco

    def no_gl(*a, **k):
        raise mujoco.FatalError("gladLoadGL error")

    _forbid_compiling(monkeypatch)
    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    assert evaluate.main([str(pair_run), "--video", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: MuJoCo cannot render here (MUJOCO_GL=") and "Traceback" not in err
    assert "gladLoadGL" in err


@pytest.mark.parametrize("egl", [True, False])
def test_mujoco_gl_defaults_to_egl_only_where_its_library_exists(egl):
    """Without a display, importing hip_jax sets ``MUJOCO_GL=egl`` only where libEGL is found:
    on a GPU node without it, ``egl`` would make dm_control's import fail (every DMC run), so
    the variable stays unset there; a value the user set is kept."""
    import subprocess
    import sys

    found = repr("libEGL.so.1" if egl else None)
    code = (f"import ctypes.util, os; ctypes.util.find_library = lambda name: {found}; "
            "import hip_jax; print(os.environ.get('MUJOCO_GL'))")
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    run = lambda e: subprocess.run([sys.executable, "-c", code], env=e, capture_output=True,
                                   text=True, check=True).stdout.strip()
    assert run(env) == ("egl" if egl else "None")
    assert run({**env, "MUJOCO_GL": "osmesa"}) == "osmesa"


def test_video_every_renders_the_logged_evaluation_and_changes_no_metric(pair_run, tmp_path):
    """``train.video_every=1``: the same chunk as ``pair_run`` (same metrics, to the bit) plus a
    clip per seed of its evaluation's first two episodes, in the folder and in TensorBoard."""
    import imageio.v2 as imageio

    from hip_jax import run_folder

    folder = tmp_path / "video"
    config = experiments.build(PAIR, "hip", "tiny", ["train.video_every=1"])
    Run(config, SEEDS, folder, progress=False).execute(max_chunks=1)
    assert json.loads((folder / "config.json").read_text())["config"]["train"]["video_every"] == 1
    assert "video_every" not in json.loads((pair_run / "config.json").read_text())["config"][
        "train"]  # off: config.json as before the option existed

    def records(d):
        lines = (d / run_folder.METRICS).read_text().splitlines()
        return [{k: v for k, v in json.loads(x).items() if k != "chunk_seconds"} for x in lines]

    for s in range(SEEDS):
        seed, plain = run_folder.seed_dir(folder, s), run_folder.seed_dir(pair_run, s)
        assert records(seed) == records(plain)
        steps = records(seed)[-1]["env_steps"]
        clips = sorted((seed / "videos").iterdir())
        assert [p.name for p in clips] == [f"eval_{steps:08d}.mp4"]
        clip = np.stack(imageio.mimread(clips[0], memtest=False))
        assert clip.shape == (20, 240, 2 * 320, 3)  # 20 agent steps, two episodes side by side
        assert clip[:, 20:].std() > 5.0
        assert np.abs(clip[-1, 20:].astype(float) - clip[0, 20:]).mean() > 0.1
        events = b"".join(p.read_bytes() for p in (seed / "tb").glob("events*"))
        assert b"eval/video" in events and b"GIF89a" in events  # tensorboardX's video: a GIF


def test_video_every_without_an_opengl_backend_exits_2(tmp_path, capsys, monkeypatch):
    import mujoco

    from hip_jax.cli import run as run_cli

    def no_gl(*a, **k):
        raise mujoco.FatalError("gladLoadGL error")

    def forbidden(*a, **k):
        raise AssertionError("the run started before the renderer was checked")

    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    monkeypatch.setattr(Run, "_take_folder", forbidden)
    with pytest.raises(SystemExit) as stop:
        run_cli.main(["--exp", PAIR, "--agent", "hip", "--preset", "tiny", "--seeds", "1",
                      "--out", str(tmp_path / "r"), "--no-progress", "train.video_every=2"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: MuJoCo cannot render here") and "Traceback" not in err


def test_clip_names_keep_their_dots(tmp_path):
    """A task of -1.5 and one of -1.25 get two files (an extension is appended, not swapped
    for the name's last dotted part)."""
    from hip_jax.report import video

    frames = np.zeros((3, 16, 16, 3), np.uint8)
    frames[1:] = 255
    written = [p for v in ("-1.5", "-1.25") for p in
               video.save(frames, tmp_path / f"hip_target_velocity{v}", fps=10.0)]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in written) == [
        "hip_target_velocity-1.25.gif", "hip_target_velocity-1.25.mp4",
        "hip_target_velocity-1.5.gif", "hip_target_velocity-1.5.mp4"]
