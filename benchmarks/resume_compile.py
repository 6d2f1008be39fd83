"""What a resume costs: the first chunk of a fresh run and of its resume, from an empty
persistent compilation cache (``benchmarks/RESULTS.md``, "A resume's first chunk").

A resumed run must take its chunk program from the cache the fresh run filled
(``hip_jax.runs.runner.Run._placed``); before that fix it compiled the chunk again. Run this once
with each runner on the same machine, side by side, each with its own empty cache directory:

    HIP_JAX_CACHE=$(mktemp -d) python benchmarks/resume_compile.py OUT \
        [--exp pendulum_2 --agent hip --preset smoke --seeds 3] [OVERRIDE ...]

(overrides as on ``hip_jax.run``'s command line, e.g. ``agent.model=dreamerv3``). On a GPU it
also splits a first chunk into compilation and work: the fresh call against its own
``chunk_seconds``, and against the resume, which takes the program from the cache.

It prints and writes ``OUT/resume_compile.json``: the wall seconds of each call, each chunk's
``chunk_seconds`` (seed 0's records), and the ``jit_chunk`` entries the cache holds after it.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", type=Path)
    p.add_argument("--exp", default="pendulum_2")
    p.add_argument("--agent", default="hip")
    p.add_argument("--preset", default="smoke")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("overrides", nargs="*", help="section.field=value, as for hip_jax.run")
    a = p.parse_intermixed_args(argv)
    if a.out.exists():
        p.error(f"{a.out} exists: the fresh run needs a new folder")

    import hip_jax

    cache = Path(hip_jax.enable_compilation_cache())
    from _common import commit

    from hip_jax import experiments
    from hip_jax.run_folder import read_metrics
    from hip_jax.runs.runner import Run

    try:
        config = experiments.build(a.exp, a.agent, a.preset, a.overrides)
    except ValueError as err:  # a bad name or value, before anything compiles
        p.error(str(err))
    result = {"commit": commit(), "exp": a.exp, "agent": a.agent, "preset": a.preset,
              "seeds": a.seeds, "overrides": a.overrides, "cache": str(cache)}
    for name in ("fresh", "resume"):  # one chunk each: the resume restores the fresh chunk's state
        t0 = time.perf_counter()
        Run(config, a.seeds, a.out, progress=False).execute(max_chunks=1)
        result[f"{name}_seconds"] = round(time.perf_counter() - t0, 1)
        print(name, result[f"{name}_seconds"], "s", flush=True)
    records = read_metrics(a.out / "seed_0" / "metrics.jsonl")
    result["chunk_seconds"] = [
        round(r["chunk_seconds"], 1) for r in records if "chunk_seconds" in r
    ]
    result["jit_chunk_entries"] = sorted(f for f in os.listdir(cache) if f.startswith("jit_chunk"))
    (a.out / "resume_compile.json").write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: result[k] for k in ("chunk_seconds", "jit_chunk_entries")}))
    return result


if __name__ == "__main__":
    main()
