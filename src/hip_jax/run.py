"""``python -m hip_jax.run``: :mod:`hip_jax.cli.run`, where the commands live."""

import sys

from hip_jax.cli.run import main

if __name__ == "__main__":
    sys.exit(main())
