"""``python -m hip_jax.latents RUN_DIR``: t-SNE panels of a finished run's latent spaces
(:mod:`hip_jax.report.latents`)."""

import sys

from hip_jax.report.latents import main

if __name__ == "__main__":
    sys.exit(main())
