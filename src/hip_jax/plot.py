"""``python -m hip_jax.plot``: :mod:`hip_jax.cli.plot`, where the commands live."""

import sys

from hip_jax.cli.plot import main

if __name__ == "__main__":
    sys.exit(main())
