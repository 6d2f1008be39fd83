"""Environment steps per second: the batched wrapper against raw MJX physics, per robot and batch.

    python benchmarks/env_throughput.py [--robots halfcheetah,hopper,walker2d]
        [--batches 1,64,1024,8192] [--steps 100] [--repeats 3] [--paper-ranges]
        [--solver ITERS/LS[,ITERS/LS...]] [--out benchmarks/RESULTS.md]

For each robot and batch size E it times jitted ``lax.scan`` loops of ``--steps`` steps, each
drawing uniform random actions inside the loop:

* ``raw``: ``vmap`` over E of ``ctrl = a`` and ``frame_skip`` calls of ``mjx.step`` on the
  unmodified model: the MJX physics-step rate, the reference;
* ``plain``: ``hip_jax.envs.wrap(make(robot), E)`` (reward, termination, divergence guard,
  auto-reset);
* ``perturbed``: the wrapper with five families under the ``intra`` schedule (period 200) and
  their ranges pinned to the nominal values (wind 0, joint 0, mass 1, friction nominal; target
  velocity in [-6, 6] only changes the reward), so that the physics is exactly the raw one and
  the difference is what sampling, resampling, model rebuilding (mass-derived fields included)
  and the wrapper cost. (``actuator`` is left out: any value of it changes the physics; it costs
  one multiplication.)
* ``paper`` (with ``--paper-ranges``): all six families with the paper's ranges, what training
  runs; its physics differs (falls, contacts, solver iterations), so its rate is not an overhead.

Environment steps per second are ``E * steps / seconds`` (median of ``--repeats`` timed runs
after one warm-up; compilation excluded); fractions are of the raw rate (1.0: the wrapper costs
nothing). Hopper and Walker2d fall under random actions and are auto-reset by the wrapper while
the raw loop keeps simulating the fallen robot, so their fractions include the resets.

``--solver 100/50,4/8`` times every column once per MuJoCo solver setting (``opt.iterations`` /
``opt.ls_iterations``, ``/noeulerdamp`` to also disable the implicit Euler damping; see
``hip_jax.envs.solver``), one row per robot, batch and setting, with a "solver" column; without
it every environment has its robot's default (``hip_jax.envs.locomotion.SOLVER_DEFAULTS``) and the
table is as before.
Results are printed as markdown and added to ``--out`` (section "Environment throughput") with
the device, date and git commit; ``--out -`` only prints.
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import time

import jax
import numpy as np
from _common import commit, compile_all, parse_solver_settings, solver_label, solver_options
from mujoco import mjx

from hip_jax import envs
from hip_jax.envs.locomotion import ROBOTS

SECTION = "## Environment throughput"


def _raw_loop(env, batch, steps):
    """A jitted scan of raw MJX physics steps (frame skip included) over a batch."""
    model, frame_skip = env.mjx_model, env.spec.frame_skip

    def one(d, a):
        d = d.replace(ctrl=a)
        return jax.lax.fori_loop(0, frame_skip, lambda _, x: mjx.step(model, x), d)

    def run(carry):
        data, key = carry

        def body(c, _):
            d, k = c
            k, sub = jax.random.split(k)
            a = jax.random.uniform(sub, (batch, env.action_size), minval=-1.0, maxval=1.0)
            return (jax.vmap(one)(d, a), k), None

        return jax.lax.scan(body, (data, key), None, length=steps)[0]

    def init(key):
        return jax.vmap(env.reset)(jax.random.split(key, batch)).data, jax.random.PRNGKey(1)

    return jax.jit(run), jax.jit(init)


def _wrapper_loop(env, batch, steps):
    """A jitted scan of wrapper steps (action repeat 1, auto-reset) over a batch."""
    benv = envs.wrap(env, batch)

    def run(carry):
        state, key = carry

        def body(c, _):
            s, k = c
            k, sub = jax.random.split(k)
            a = jax.random.uniform(sub, (batch, env.action_size), minval=-1.0, maxval=1.0)
            return (benv.step(s, a), k), None

        return jax.lax.scan(body, (state, key), None, length=steps)[0]

    return jax.jit(run), jax.jit(lambda key: (benv.reset(key), jax.random.PRNGKey(1)))


def _pinned(robot: str, **solver):
    """Five families at their nominal values, resampled every 200 steps (see the docstring)."""
    probe = envs.make(robot, ("friction",), schedule="inter")
    f0 = float(np.max(probe.perturbations.nominal_friction))
    return envs.make(robot, ("wind", "joint", "mass", "friction", "target_velocity"), "intra",
                     period=200, wind=(0.0, 0.0), joint=(0.0, 0.0), mass=(1.0, 1.0),
                     friction=(f0, f0), **solver)


def _compile_jobs(jobs, workers):
    """Compiles every ``(loop, init)`` job, the initial states' programs too, in one thread pool.

    Returns ``(compiled loop, its initial carry, compile seconds of the loop)`` per job.
    """
    key = jax.random.PRNGKey(0)
    lowered = []
    for loop, init in jobs:
        lowered += [init.lower(key), loop.lower(jax.eval_shape(init, key))]
    done = compile_all(lowered, workers)
    return [(done[2 * i + 1][0], done[2 * i][0](key), done[2 * i + 1][1])
            for i in range(len(jobs))]


def _rate(fn, carry, batch, steps, repeats):
    carry = jax.block_until_ready(fn(carry))  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        carry = jax.block_until_ready(fn(carry))
        times.append(time.perf_counter() - t)
    return batch * steps / float(np.median(times))


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", default=",".join(ROBOTS))
    p.add_argument("--batches", default="1,64,1024,8192")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--paper-ranges", action="store_true")
    p.add_argument("--solver", default="",
                   help="MuJoCo solver settings ITERS/LS[/noeulerdamp],... to time side by side "
                        "(default: each robot's)")
    p.add_argument("--compile-workers", type=int, default=os.cpu_count() or 1,
                   help="programs compiled at once (default: one per CPU core)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "RESULTS.md"))
    args = p.parse_args(argv)
    robots = [r for r in args.robots.split(",") if r]
    bad = [r for r in robots if r not in ROBOTS]
    if bad:
        raise ValueError(f"unknown robots {bad}; allowed: {tuple(ROBOTS)}")
    batches = [int(b) for b in args.batches.split(",") if b]
    solvers = parse_solver_settings(args.solver) if args.solver.strip() else [None]
    col = "solver | " if args.solver.strip() else ""
    if any(b <= 0 for b in batches) or args.steps <= 0 or args.repeats <= 0:
        raise ValueError("--batches, --steps and --repeats must be positive")

    dev = jax.devices()[0]
    lines = [
        f"### {dev.device_kind} ({dev.platform}), {datetime.date.today().isoformat()}, "
        f"commit {commit()}",
        "",
        f"`python benchmarks/env_throughput.py {' '.join(argv or sys.argv[1:])}` "
        f"(JAX {jax.__version__}, {args.steps} steps, median of {args.repeats}). Environment "
        "steps per second; in brackets the fraction of the raw MJX rate.",
        "",
        f"| robot | envs | {col}raw MJX | wrapper | wrapper + 5 families (nominal values), intra |"
        + (" wrapper + 6 families (paper ranges), intra |" if args.paper_ranges else ""),
        "|---|---|---|---|---|" + ("---|" if col else "") + ("---|" if args.paper_ranges else ""),
    ]
    jobs, keys = [], []
    for robot in robots:
        for solver in solvers:
            opts = solver_options(solver)
            variants = [("plain", envs.make(robot, **opts)), ("perturbed", _pinned(robot, **opts))]
            if args.paper_ranges:
                variants.append(("paper", envs.make(robot, envs.FAMILIES, "intra", period=200,
                                                    **opts)))
            for b in batches:
                jobs.append(_raw_loop(variants[0][1], b, args.steps))
                keys.append((robot, b, solver, "raw"))
                for name, env in variants:
                    jobs.append(_wrapper_loop(env, b, args.steps))
                    keys.append((robot, b, solver, name))
    t0 = time.perf_counter()
    compiled = _compile_jobs(jobs, args.compile_workers)
    print(f"compiled {len(jobs)} programs in {time.perf_counter() - t0:.0f} s on "
          f"{args.compile_workers} threads (longest {max(c for *_, c in compiled):.0f} s, "
          f"sum {sum(c for *_, c in compiled):.0f} s)",
          flush=True)
    rates = {}
    for k, (fn, carry, _) in zip(keys, compiled, strict=True):
        rates[k] = _rate(fn, carry, k[1], args.steps, args.repeats)
        print(f"{k}: {rates[k]:,.0f} env steps/s", flush=True)
    names = ["plain", "perturbed"] + (["paper"] if args.paper_ranges else [])
    for robot in robots:
        for b in batches:
            for solver in solvers:
                raw = rates[(robot, b, solver, "raw")]
                cells = [f"{raw:,.0f}"] + [f"{rates[(robot, b, solver, n)]:,.0f} "
                                           f"({rates[(robot, b, solver, n)] / raw:.2f})"
                                           for n in names]
                if solver is not None:
                    cells.insert(0, solver_label(solver))
                row = f"| {robot} | {b} | " + " | ".join(cells) + " |"
                lines.append(row)
                print(row, flush=True)
    block = "\n".join(lines) + "\n"
    print(block)
    if args.out != "-":
        _write(args.out, block)
    return block


def _write(path: str, block: str) -> None:
    """Adds ``block`` at the end of the section "Environment throughput" (made if absent)."""
    text = open(path).read() if os.path.exists(path) else "# Benchmark results\n"
    if SECTION not in text:
        text = text.rstrip("\n") + "\n\n" + SECTION + "\n"
    start = text.index(SECTION) + len(SECTION)
    end = text.find("\n## ", start)
    end = len(text) if end < 0 else end + 1
    head, tail = text[:end].rstrip("\n"), text[end:]
    with open(path, "w") as f:
        f.write(head + "\n\n" + block + ("\n" + tail if tail else ""))


if __name__ == "__main__":
    main()
