"""``python -m hip_jax.latents``: :mod:`hip_jax.cli.latents`, where the commands live."""

import sys

from hip_jax.cli.latents import main

if __name__ == "__main__":
    sys.exit(main())
