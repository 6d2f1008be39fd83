"""``python -m hip_jax.run``: train one agent of one experiment, its seeds vmapped in one program.

    python -m hip_jax.run --exp hopper_mass_intra --agent hip --seeds 3 --preset paper
    python -m hip_jax.run --exp halfcheetah_target_velocity_inter agent.model_lr=3e-4 period=100
    python -m hip_jax.run --exp cup_catch --agent vanilla agent.model=dreamerv3 behavior=dreamerv3
    python -m hip_jax.run --list

Overrides are ``key=value`` with ``section.field`` keys (``env.``, ``agent.``, ``train.``) or a bare
field name when it is unique. A bad experiment, agent, preset, field or value is reported before
anything compiles, with what is allowed, and exits with code 2.

Exit codes: 0 done; 2 bad input, or a run folder that cannot be used (another config, in use by
another process, cannot be created or written, no readable checkpoint); 3 a non-finite loss or
parameter; 4 a write failed (a full disk): rerun to resume; 143 / 130 stopped by SIGTERM / SIGINT
at a chunk boundary with a checkpoint: rerun to resume (a second signal stops at once).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hip_jax import experiments
from hip_jax.cli.args import fail, parse


def parser(prog: str = "python -m hip_jax.run") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--exp", default="halfcheetah_target_velocity_inter",
                   help="experiment name (--list shows them)")
    p.add_argument("--agent", default="hip", help=f"one of {list(experiments.AGENTS)}")
    p.add_argument("--seeds", type=int, default=1, help="number of seeds, vmapped")
    p.add_argument("--seed-offset", type=int, default=0, help="first seed id")
    p.add_argument("--preset", default="paper", help=f"one of {list(experiments.PRESETS)}")
    p.add_argument("--out", default=None, help="run folder (default runs/<exp>/<agent>-<preset>)")
    p.add_argument("--devices", default=None,
                   help="'all' or a number: place the seed axis on a mesh of that many devices "
                   "(default: no mesh, the first device)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--extend", action="store_true",
                   help="continue the run in --out, of a smaller train.env_steps, to this one "
                   "(the metrics are those of a run with this budget from the start)")
    add_distributed_args(p)
    p.add_argument("--list", action="store_true", help="list the experiments and exit")
    p.add_argument("overrides", nargs="*", help="key=value config overrides")
    return p


def print_list(out=None) -> None:
    reg = experiments.registry()
    width = max(len(n) for n in reg)
    for name, exp in reg.items():
        print(f"{name:<{width}}  {exp.description}  [{exp.paper}]", file=out)


def add_distributed_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("several hosts (jax.distributed)")
    g.add_argument("--distributed", action="store_true",
                   help="call jax.distributed.initialize() first (one process per host; the "
                   "cluster is detected from SLURM, Open MPI, ... unless the options below say)")
    g.add_argument("--coordinator", default=None, help="HOST:PORT of process 0")
    g.add_argument("--num-processes", type=int, default=None)
    g.add_argument("--process-id", type=int, default=None)


def initialize_distributed(args) -> None:
    """``jax.distributed.initialize`` from the command line's options (if asked for)."""
    explicit = (args.coordinator, args.num_processes, args.process_id)
    if not args.distributed:
        if any(v is not None for v in explicit):
            raise ValueError("--coordinator/--num-processes/--process-id need --distributed")
        return
    import jax

    try:
        jax.distributed.initialize(coordinator_address=args.coordinator,
                                   num_processes=args.num_processes, process_id=args.process_id)
    except (RuntimeError, ValueError) as err:
        raise ValueError(f"--distributed: jax.distributed.initialize failed: {err}") from None


def select_devices(spec: str | None):
    """The devices of the seed mesh: () for None (no mesh), all of them, or the first n."""
    import jax

    if spec is None:
        return ()
    devices = jax.devices()
    if spec == "all":
        return tuple(devices)
    try:
        n = int(spec)
    except ValueError:
        raise ValueError(f"--devices={spec!r} is invalid: allowed 'all' or a number "
                         f"from 1 to {len(devices)}") from None
    if not 1 <= n <= len(devices):
        raise ValueError(f"--devices={n} is invalid: allowed 'all' or a number from 1 to "
                         f"{len(devices)}")
    return tuple(devices[:n])


def main(argv=None) -> int:
    args = parse(parser(), argv)
    if args.list:
        print_list()
        return 0
    try:
        config = experiments.build(args.exp, args.agent, args.preset, args.overrides)
        if args.seeds < 1:
            raise ValueError(f"--seeds={args.seeds} is invalid: allowed an integer >= 1")
        initialize_distributed(args)
        devices = select_devices(args.devices)
        out = Path(args.out or Path("runs") / args.exp / f"{args.agent}-{args.preset}")
        import hip_jax
        from hip_jax.runs.runner import Run

        hip_jax.enable_compilation_cache()
        run = Run(config, args.seeds, out, offset=args.seed_offset, devices=devices,
                  progress=not args.no_progress, extend=args.extend)
    except ValueError as err:
        fail(str(err))
    print(f"run folder: {out}  (exp={args.exp} agent={args.agent} seeds={args.seeds} "
          f"preset={args.preset})", flush=True)
    result = execute(run)
    if isinstance(result, int):
        return result
    print("final evaluation return per seed:",
          ", ".join(f"{r:.1f}" for r in result["final_eval_return"]))
    return 0


def execute(run) -> dict | int:
    """``run.execute()``'s result, or the command's exit code of a run that stopped early (the
    module docstring lists them), its message printed on stderr; a run folder that cannot be
    used exits here with code 2 (:func:`fail`)."""
    from hip_jax.report.video import RenderError
    from hip_jax.runs.runner import NonFiniteError, Preempted, RunFolderError, RunWriteError

    try:
        return run.execute()
    except Preempted as err:
        print(f"hip_jax: {err}", file=sys.stderr, flush=True)
        return err.exit_code
    except NonFiniteError as err:
        print(f"error: {err}", file=sys.stderr)
        return 3
    except RunWriteError as err:
        print(f"error: {err}", file=sys.stderr)
        return 4
    except (RunFolderError, RenderError) as err:  # not ValueError: JAX's runtime errors are
        fail(str(err))  # ValueErrors too


if __name__ == "__main__":
    sys.exit(main())
