"""``python -m hip_jax.sweep``: every agent of an experiment over many seeds, with statistics.

    python -m hip_jax.sweep --exp hopper_mass_intra --agents hip,vanilla,oracle --seeds 10
    python -m hip_jax.sweep --exp cheetah_4 --seeds 10 --devices all      # seeds over all GPUs

Each agent runs its seeds vmapped in one compiled program (:mod:`hip_jax.runs.runner`), into
``OUT/<agent>/`` (one ``seed_<k>/`` per seed). Then ``OUT/summary.csv``, ``OUT/curves.png``
(evaluation return against environment steps: interquartile mean over seeds with a 95%
stratified-bootstrap band) and ``OUT/final_table.md`` (IQM, mean, median with 95% CIs) are
written. Running the same command again skips finished agents and resumes unfinished ones from
their last checkpoint. Overrides (``key=value``) apply to every agent. Exit codes as
``python -m hip_jax.run``'s (3 when an agent's run went non-finite, the others run on); SIGTERM or
SIGINT stop the sweep at the next chunk boundary of the run in progress (143 / 130) and no later
agent starts.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from hip_jax import experiments
from hip_jax.cli.args import fail, parse
from hip_jax.cli.run import add_distributed_args, execute, initialize_distributed, select_devices


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m hip_jax.sweep",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--exp", required=True, help="experiment name (python -m hip_jax.run --list)")
    p.add_argument("--agents", default=None,
                   help="comma-separated, from " + ",".join(experiments.AGENTS)
                   + " (default: the experiment's agents)")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--preset", default="paper", help=f"one of {list(experiments.PRESETS)}")
    p.add_argument("--out", default=None, help="sweep folder (default sweeps/<exp>-<preset>)")
    p.add_argument("--devices", default=None,
                   help="'all' or a number: a mesh of that many devices for the seeds "
                   "(default: no mesh, the first device)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--extend", action="store_true",
                   help="continue every agent's run in --out to a larger train.env_steps")
    add_distributed_args(p)
    p.add_argument("overrides", nargs="*", help="key=value config overrides")
    args = parse(p, argv)
    try:
        exp = experiments.get(args.exp)
        agents = tuple(a for a in (args.agents.split(",") if args.agents else exp.agents) if a)
        for a in agents:
            if a not in experiments.AGENTS:
                raise ValueError(f"--agents: unknown agent {a!r}: allowed "
                                 f"{list(experiments.AGENTS)}")
        if not agents:
            raise ValueError(f"--agents={args.agents!r} is invalid: allowed a comma-separated "
                             f"list of {list(experiments.AGENTS)}")
        if args.seeds < 1:
            raise ValueError(f"--seeds={args.seeds} is invalid: allowed an integer >= 1")
        configs = {a: experiments.build(args.exp, a, args.preset, args.overrides) for a in agents}
        initialize_distributed(args)
        devices = select_devices(args.devices)
        out = Path(args.out or Path("sweeps") / f"{args.exp}-{args.preset}")
        import hip_jax
        from hip_jax.runs.runner import Run

        hip_jax.enable_compilation_cache()
        runs = {a: Run(c, args.seeds, out / a, devices=devices, progress=not args.no_progress,
                       extend=args.extend) for a, c in configs.items()}
    except ValueError as err:
        fail(str(err))
    from hip_jax.report.plots import make_report
    from hip_jax.runs import preemption

    failed = []
    with preemption.catch_signals() as stop:  # one set of handlers for every run of the sweep
        for agent, run in runs.items():
            if stop.requested:  # between two runs: the finished ones are checkpointed
                print(f"hip_jax: stopped by {signal.Signals(stop.signum).name} before agent "
                      f"{agent}: rerun the same command to resume", file=sys.stderr)
                return preemption.exit_code(stop.signum)
            print(f"[sweep] {args.exp}: agent {agent}, {args.seeds} seeds -> {run.run_dir}",
                  flush=True)
            result = execute(run)
            if result == 3:  # non-finite: the other agents may still run
                failed.append(agent)
            elif isinstance(result, int):  # preempted (128 + signal) or a failed write (4)
                return result
            else:
                print(f"[sweep] {agent}: final evaluation return per seed "
                      + ", ".join(f"{r:.1f}" for r in result["final_eval_return"]), flush=True)
    import jax

    if jax.process_index() == 0:  # several hosts: process 0 writes the report
        paths = make_report(out, out / "curves.png", title=f"{args.exp} ({args.preset})")
        for path in paths.values():
            print(f"[sweep] wrote {path}")
    return 3 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
