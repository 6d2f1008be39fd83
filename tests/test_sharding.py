"""Seeds sharded over several devices give the same per-seed metrics as one device.

Runs in subprocesses with simulated CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=N``): a tiny run of 4 seeds on one device
without a mesh (the default path), on a mesh of four devices of one process, and on a mesh of
2 x 2 devices of two processes joined by ``jax.distributed`` (as two hosts would be), through
the command line's ``--distributed``.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap

from hip_jax import run_folder

SCRIPT = textwrap.dedent("""
    import json, sys
    import jax
    import hip_jax
    from hip_jax import experiments
    from hip_jax import run_folder
    from hip_jax.runs.runner import Run
    hip_jax.enable_compilation_cache()
    assert len(jax.devices()) == 4, jax.devices()
    config = experiments.build("pendulum_2", "hip", "tiny", ["train.env_steps=240"])
    out = {}
    # "one": no mesh (the default); "all": the seed axis on a mesh of the four devices
    for name, devices in (("one", ()), ("all", tuple(jax.devices()))):
        run = Run(config, 4, sys.argv[1] + "/" + name, devices=devices, progress=False)
        run.execute()
        out[name] = [run_folder.read_metrics(run_folder.metrics_path(run.run_dir, s))
                     for s in range(4)]
    print("RESULT" + json.dumps(out))
""")


# Process 1 reaches its first gather 40 s after process 0 (as when its compile is slower on a busy
# machine): XLA's CPU collectives give up after 30 s, so this passes only through the runner's
# barrier in front of each gather.
LATE = textwrap.dedent("""
    import runpy, sys, time
    from hip_jax.runs import runner
    gather = runner._to_host
    calls = []
    def late(tree, name="gather"):
        if not calls:
            time.sleep(40)
        calls.append(name)
        return gather(tree, name)
    runner._to_host = late
    sys.argv[0] = "hip_jax.run"
    runpy.run_module("hip_jax.run", run_name="__main__")
""")


def _two_hosts(out_dir) -> list[list[dict]]:
    """The same run as two processes of 2 devices each (``--distributed`` on localhost)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    procs = [subprocess.Popen(
        [sys.executable, *(("-c", LATE) if i else ("-m", "hip_jax.run")),
         "--exp", "pendulum_2", "--agent", "hip", "--preset", "tiny", "--seeds", "4",
         "--devices", "all", "--no-progress",
         "--out", str(out_dir), "--distributed", "--coordinator", f"127.0.0.1:{port}",
         "--num-processes", "2", "--process-id", str(i), "train.env_steps=240"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env) for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=1500)
        assert p.returncode == 0, err[-4000:]
    assert run_folder.read_json(out_dir, run_folder.CONFIG)["seeds"] == 4
    return [run_folder.read_metrics(run_folder.metrics_path(out_dir, s)) for s in range(4)]


def test_sharded_seeds_match_unsharded(tmp_path):
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4"}
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path)], capture_output=True,
                          text=True, timeout=1500, env=env)
    assert proc.returncode == 0, proc.stderr[-4000:]
    out = json.loads(proc.stdout.split("RESULT", 1)[1])
    out["hosts"] = _two_hosts(tmp_path / "hosts")
    drop = ("chunk_seconds",)
    for name in ("all", "hosts"):
        for s in range(4):
            one = [{k: v for k, v in r.items() if k not in drop} for r in out["one"][s]]
            sharded = [{k: v for k, v in r.items() if k not in drop} for r in out[name][s]]
            assert len(one) == len(sharded) > 0, name
            for a, b in zip(one, sharded, strict=True):
                assert a.keys() == b.keys()
                for k in a:
                    if isinstance(a[k], float):
                        assert abs(a[k] - b[k]) <= 1e-5 * max(1.0, abs(a[k])), (name, s, k)
                    else:
                        assert a[k] == b[k], (name, s, k)
    # Seeds differ from each other (the sharded program did not replicate one seed).
    assert out["all"][0][-1]["model_loss"] != out["all"][1][-1]["model_loss"]
