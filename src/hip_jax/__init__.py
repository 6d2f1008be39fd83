"""hip_jax: adaptive world models (HiP-Dreamer) in JAX/Flax on MuJoCo MJX.

Paper: "Adaptive World Models: Learning Behaviors by Latent Imagination Under Non-Stationarity".
"""

from __future__ import annotations

import os

__version__ = "0.1.0"



def _default_gl() -> None:
    """MuJoCo and dm_control pick their OpenGL backend when first imported: on a machine without
    a display, EGL (headless rendering: ``python -m hip_jax.evaluate --video``) where its library
    exists, unless MUJOCO_GL says otherwise. Where it does not (a GPU node without libEGL),
    MUJOCO_GL stays unset: dm_control then imports without a renderer instead of failing on
    ``MUJOCO_GL=egl``, and only rendering reports that no backend exists."""
    if "MUJOCO_GL" in os.environ or os.environ.get("DISPLAY"):
        return
    import ctypes.util

    if ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"


_default_gl()


def enable_compilation_cache(path: str | None = None) -> str:
    """Turn on JAX's persistent compilation cache (on by default for the command line and tests).

    The directory defaults to ``$HIP_JAX_CACHE`` or ``~/.cache/hip_jax/jax``.
    """
    import jax

    path = path or os.environ.get("HIP_JAX_CACHE") or os.path.expanduser("~/.cache/hip_jax/jax")
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
