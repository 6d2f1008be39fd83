"""The package outside the repository: a wheel built from this checkout, installed into a folder of
its own, carries the experiment registry as package data (``hip_jax/experiments/*.toml``), lists
every experiment and trains a tiny run from a working directory that is not the repository.

The wheel is built from a copy of the files a source distribution needs (``pyproject.toml``,
``README.md``, ``src/``), so the checkout gets no ``build/`` or ``*.egg-info``. The test is skipped
only where pip cannot fetch the build backend (no package registry reachable); any other build
failure fails it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from hip_jax import experiments

ROOT = Path(__file__).resolve().parents[1]
NO_REGISTRY = ("No matching distribution", "Could not find a version", "NewConnectionError",
               "Network is unreachable")


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    source = tmp_path_factory.mktemp("source")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, source / name)
    shutil.copytree(ROOT / "src", source / "src",
                    ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    wheels = tmp_path_factory.mktemp("wheels")
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                            str(wheels), str(source)], capture_output=True, text=True,
                           timeout=900)
    if build.returncode != 0 and any(s in build.stderr for s in NO_REGISTRY):
        pytest.skip(f"no wheel can be built here (the build backend cannot be fetched): "
                    f"{build.stderr.strip().splitlines()[-1]}")
    assert build.returncode == 0, build.stderr[-3000:]
    (wheel,) = wheels.glob("hip_jax-*.whl")
    with zipfile.ZipFile(wheel) as z:
        shipped = sorted(n for n in z.namelist() if n.startswith("hip_jax/experiments/"))
    assert shipped == ["hip_jax/experiments/__init__.py", "hip_jax/experiments/dmc.toml",
                       "hip_jax/experiments/paper.toml", "hip_jax/experiments/studies.toml"]
    target = tmp_path_factory.mktemp("site")
    install = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index",
                              "-q", "--target", str(target), str(wheel)],
                             capture_output=True, text=True, timeout=600)
    assert install.returncode == 0, install.stderr[-3000:]
    return target


def _outside(target: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    """``python ARGS`` from ``cwd`` with the installed wheel first on the path (before this
    checkout's editable install) and no ``HIP_JAX_EXPERIMENTS``."""
    env = {k: v for k, v in os.environ.items() if k != "HIP_JAX_EXPERIMENTS"}
    env["PYTHONPATH"] = str(target)
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=900)


def test_the_installed_wheel_lists_every_experiment_and_trains_from_another_folder(
        installed, tmp_path):
    where = _outside(installed, tmp_path, "-c", "import hip_jax; print(hip_jax.__file__)")
    assert where.returncode == 0, where.stderr[-3000:]
    assert Path(where.stdout.strip()).is_relative_to(installed), where.stdout  # not the checkout

    listed = _outside(installed, tmp_path, "-m", "hip_jax.run", "--list")
    assert listed.returncode == 0, listed.stderr[-3000:]
    names = experiments.names()
    assert len(names) > 40
    missing = [n for n in names if n not in listed.stdout.split()]
    assert not missing, f"the wheel's registry lacks {missing}"

    # the same program as tests/test_runner.py's tiny runs (a cache hit once those have run)
    out = tmp_path / "run"
    run = _outside(installed, tmp_path, "-m", "hip_jax.run", "--exp", "pendulum_2", "--agent",
                   "hip", "--seeds", "2", "--preset", "tiny", "--out", str(out), "--no-progress")
    assert run.returncode == 0, run.stderr[-3000:]
    done = json.loads((out / "done.json").read_text())
    assert done, done
    assert (out / "seed_1" / "metrics.jsonl").read_text().strip()
