"""``python -m hip_jax.evaluate``: :mod:`hip_jax.cli.evaluate`, where the commands live."""

import sys

from hip_jax.cli.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
