"""Test-wide setup: JAX's persistent compilation cache, so repeated runs skip recompilation."""

import hip_jax

hip_jax.enable_compilation_cache()
