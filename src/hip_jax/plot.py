"""``python -m hip_jax.plot DIR``: curves and tables of a run or sweep folder
(:mod:`hip_jax.report.plots`)."""

import sys

from hip_jax.report.plots import main

if __name__ == "__main__":
    sys.exit(main())
