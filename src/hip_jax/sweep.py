"""``python -m hip_jax.sweep``: :mod:`hip_jax.cli.sweep`, where the commands live."""

import sys

from hip_jax.cli.sweep import main

if __name__ == "__main__":
    sys.exit(main())
