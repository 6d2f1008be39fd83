"""``python -m hip_jax.latents RUN_DIR [OTHER_RUN_DIR ...] [--seed K] [--out PNG]``: the t-SNE
panels of the latent task and state spaces of finished runs (paper, Appendix C.6, Figure 5;
:mod:`hip_jax.report.latents`). A missing folder or file prints ``error: ...`` and exits with
code 2.

``--record`` first writes each RUN_DIR's ``latents.npz`` from its newest usable checkpoint, as a
finished run does at its end (:meth:`hip_jax.runs.runner.Run.record_latents`): the panels
of a run stopped before its budget, as it was at that checkpoint.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hip_jax.cli.args import parse
from hip_jax.report.latents import FILE_NAME, LatentsFileError, figure_from_runs


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m hip_jax.latents RUN_DIR [OTHER_RUN_DIR ...]``: see the module docstring."""
    parser = argparse.ArgumentParser(
        prog="python -m hip_jax.latents",
        description="t-SNE panels of the latent task and state spaces of finished runs "
                    "(paper, Appendix 'Latent Space Visualizations', Figure 5) from "
                    f"RUN_DIR/{FILE_NAME}.")
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR",
                        help="run folders; the first gives the task and state panels, the others "
                             "(e.g. vanilla, oracle) their state panels")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed id to draw (default: the first seed of each file)")
    parser.add_argument("--out", default=None, help="PNG to write (default RUN_DIR/latents.png)")
    parser.add_argument("--perplexity", type=float, default=30.0)
    parser.add_argument("--max-points", type=int, default=3000,
                        help="t-SNE points per panel at most (a random subset beyond)")
    parser.add_argument("--threads", type=int, default=1, help="OpenMP threads of t-SNE")
    parser.add_argument("--record", action="store_true",
                        help="first record RUN_DIR/latents.npz from the newest checkpoint (a run "
                             "stopped before its end)")
    args = parse(parser, argv)
    if args.record:
        from hip_jax.run_folder import RunFolderError
        from hip_jax.runs.runner import Run

        for run_dir in args.run_dirs:
            try:
                print(f"recorded {Run.from_folder(run_dir, progress=False).record_latents()}")
            except (RunFolderError, ValueError) as err:
                print(f"error: {err}", file=sys.stderr)
                return 2
    try:
        out = figure_from_runs(args.run_dirs, args.out, args.seed, args.perplexity,
                               args.max_points, args.threads)
    except (LatentsFileError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
