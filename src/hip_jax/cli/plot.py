"""``python -m hip_jax.plot DIR [--out FILE] [--at-step N|common]``: curves and tables of a run
or sweep folder.

Reads every ``seed_<k>/metrics.jsonl`` below ``DIR`` and writes ``curves.png``, ``summary.csv``
and ``final_table.md`` (:mod:`hip_jax.report.plots` says what each holds).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from hip_jax.cli.args import parse
from hip_jax.report.plots import make_report


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m hip_jax.plot",
        description="Plot evaluation curves (IQM, 95%% bootstrap CI) and write summary.csv and "
        "final_table.md for a run folder or a sweep folder.",
    )
    parser.add_argument("directory", help="run folder (with seed_<k>/) or a sweep folder above")
    parser.add_argument("--out", help="PNG path (default DIR/curves.png); tables go beside it")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap resamples")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    parser.add_argument("--title", help="figure title (default: the folder name)")
    parser.add_argument("--at-step", help="report the runs as they were at N env steps, or "
                        "'common': at the largest evaluation step every seed of every agent "
                        "reached (runs stopped at different points compare at equal budget)")
    args = parse(parser, argv)
    at_step = args.at_step
    if at_step is not None and at_step != "common":
        try:
            at_step = int(at_step)
        except ValueError:
            parser.error(f"--at-step {at_step!r}: allowed an integer >= 1 or 'common'")
    if not os.path.isdir(args.directory):
        parser.error(f"directory {args.directory!r} does not exist or is not a folder")
    if args.reps < 1:
        parser.error(f"--reps {args.reps}: must be >= 1")
    try:
        paths = make_report(args.directory, args.out, args.reps, args.seed, args.title,
                            at_step)
    except ValueError as err:
        parser.error(str(err))
    for path in paths.values():
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
