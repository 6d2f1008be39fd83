"""The wall time of a CPU study, as a user runs one: several agents x seeds of one experiment,
each agent one ``python -m hip_jax.run`` process, for a few chunks; the time to the first chunk
(compilation) and per chunk, and the projected wall time of the whole study.

    python benchmarks/study_time.py OUT --exp halfcheetah_target_velocity_signed_pair_inter \\
        [--agents hip,vanilla,oracle] [--seeds 5] [--preset smoke] [--chunks 4] \\
        [--mode side|sequential] [--src DIR] [--cold] [--budget 200000] [--label NAME] \\
        [key=value overrides, e.g. agent.behavior=dreamerv3_tanh train.eval_episodes=8]

``--mode side``: the agents' processes at once (the studies' way on 2 cores); ``sequential``:
one after another, each with every core. ``--src``: the ``src`` folder of the hip_jax to time
(another checkout: before / after a change, on the same machine and in the same hour);
``--cold``: an empty persistent compilation cache (a first run), else the user's (warm when
the same programs ran before). Each process runs ``train.env_steps = seed_steps + chunks x
(the env steps of one chunk)``; its records give ``chunk_seconds``. Per agent: ``first`` (the
process's start to its first chunk's record: import, build, compile, the first chunk),
``chunk`` (the median of the later chunks) and the projection for ``--budget`` env steps:
``first + (chunks of the budget - 1) x chunk``, and for the study, with ``side``, the largest
agent's projection, with ``sequential`` their sum. Appends one JSON line per call to
``OUT/study_time.jsonl`` and prints a table row.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import commit

REPO = Path(__file__).resolve().parents[1]


def _records(folder: Path) -> list[dict]:
    path = folder / "seed_0" / "metrics.jsonl"
    if not path.exists():
        return []
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def _chunk_env_steps(args, src: Path) -> tuple[int, int]:
    """(seed_steps, env steps of one chunk) of the config, read through the timed hip_jax."""
    code = ("import json, sys; from hip_jax import experiments; from hip_jax.training.trainer "
            "import Trainer; c = experiments.build(sys.argv[1], sys.argv[2], sys.argv[3], "
            "sys.argv[4:]); t = Trainer(c); print(json.dumps([c.train.seed_steps, "
            "c.train.num_envs * t.epoch_steps * c.env.action_repeat * c.train.eval_every]))")
    out = subprocess.run([sys.executable, "-c", code, args.exp, args.agents.split(",")[0],
                          args.preset, *args.overrides], env=_env(src, None), check=True,
                         capture_output=True, text=True).stdout
    seed, chunk = json.loads(out.strip().splitlines()[-1])
    return int(seed), int(chunk)


def _env(src: Path, cache: str | None) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src))
    if cache is not None:
        env["HIP_JAX_CACHE"] = cache
    return env


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--exp", required=True)
    p.add_argument("--agents", default="hip,vanilla,oracle")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--preset", default="smoke")
    p.add_argument("--chunks", type=int, default=4)
    p.add_argument("--mode", choices=("side", "sequential"), default="side")
    p.add_argument("--src", default=str(REPO / "src"))
    p.add_argument("--cold", action="store_true")
    p.add_argument("--budget", type=int, default=200_000)
    p.add_argument("--label", default="")
    p.add_argument("overrides", nargs="*")
    args = p.parse_intermixed_args(argv)  # overrides may follow the options
    if args.chunks < 2:
        p.error("--chunks must be >= 2 (one to compile, one or more to time)")
    out, src = Path(args.out), Path(args.src)
    out.mkdir(parents=True, exist_ok=True)
    seed_steps, per_chunk = _chunk_env_steps(args, src)
    steps = seed_steps + args.chunks * per_chunk
    cache = tempfile.mkdtemp(prefix="hip_jax_cache_") if args.cold else None
    work = Path(tempfile.mkdtemp(prefix="study_time_", dir=out))
    agents = args.agents.split(",")

    def start(agent):
        cmd = [sys.executable, "-m", "hip_jax.run", "--exp", args.exp, "--agent", agent,
               "--seeds", str(args.seeds), "--preset", args.preset, "--out",
               str(work / agent), "--no-progress", *args.overrides,
               f"train.env_steps={steps}"]
        log = open(work / f"{agent}.log", "w")
        return subprocess.Popen(cmd, env=_env(src, cache), stdout=log, stderr=subprocess.STDOUT)

    t0, started, ended = time.time(), {}, {}
    if args.mode == "side":
        procs = {a: start(a) for a in agents}
        started = {a: t0 for a in agents}
        for a, proc in procs.items():
            if proc.wait():
                raise SystemExit(f"{a} failed: see {work / (a + '.log')}")
            ended[a] = time.time()
    else:
        for a in agents:
            started[a] = time.time()
            if start(a).wait():
                raise SystemExit(f"{a} failed: see {work / (a + '.log')}")
            ended[a] = time.time()
    wall = time.time() - t0
    budget_chunks = math.ceil((args.budget - seed_steps) / per_chunk)
    rows = {}
    for a in agents:
        recs = [r for r in _records(work / a) if r.get("chunk_seconds") is not None]
        secs = [r["chunk_seconds"] for r in recs]
        later = float(np.median(secs[1:]))
        run_s = ended[a] - started[a]
        first = run_s - sum(secs[1:])  # start to the first chunk's record, latents etc. aside
        rows[a] = dict(first=first, first_chunk=secs[0], chunk=later, chunks=secs,
                       run_seconds=run_s, projection=first + (budget_chunks - 1) * later)
    study = (max if args.mode == "side" else sum)(r["projection"] for r in rows.values())
    record = dict(label=args.label, date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                  commit=commit(), src=str(src), exp=args.exp, agents=agents, seeds=args.seeds,
                  preset=args.preset, overrides=args.overrides, mode=args.mode, cold=args.cold,
                  chunks=args.chunks, chunk_env_steps=per_chunk, budget=args.budget,
                  wall=wall, agents_time=rows, study_projection=study)
    with open(out / "study_time.jsonl", "a") as f:
        f.write(json.dumps(record) + "\n")
    cells = "  ".join(f"{a}: first {r['first']:.0f} s, chunk {r['chunk']:.1f} s"
                      for a, r in rows.items())
    print(f"{args.label or args.mode}: wall {wall:.0f} s ({args.chunks} chunks); {cells}; "
          f"projected study of {args.budget:,} env steps: {study / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
