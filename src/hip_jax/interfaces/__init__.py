"""The environments for code outside hip_jax, by environment or experiment name (the
experiment registry's entries included) with the command line's overrides
(:mod:`hip_jax.interfaces.named`):

- ``brax_env(name, **overrides)``: a ``brax.envs.Env`` (:mod:`~.brax_interface`);
- ``gymnasium_vector_env(name, num_envs, **overrides)``: a ``gymnasium.vector.VectorEnv``, and
  ``gymnasium_env(name, **overrides)``: a ``gymnasium.Env`` (:mod:`~.gymnasium_interface`).

Brax and Gymnasium are imported when one of them is first called, not with this package. This
layer sits above the environments and the registry (it reads both), so neither imports it.
"""

from hip_jax.envs import _mjx  # noqa: F401  (before Brax: MJX without Warp's import messages)


def brax_env(name: str, *, task_in_obs: bool = False, **overrides):
    """``name`` as a ``brax.envs.Env`` (:func:`hip_jax.interfaces.brax_interface.brax_env`)."""
    from hip_jax.interfaces import brax_interface

    return brax_interface.brax_env(name, task_in_obs=task_in_obs, **overrides)


def gymnasium_vector_env(name: str, num_envs: int, *, task_in_obs: bool = False,
                         **overrides):
    """``num_envs`` copies of ``name`` as one ``gymnasium.vector.VectorEnv``
    (:func:`hip_jax.interfaces.gymnasium_interface.gymnasium_vector_env`)."""
    from hip_jax.interfaces import gymnasium_interface

    return gymnasium_interface.gymnasium_vector_env(name, num_envs, task_in_obs=task_in_obs,
                                                    **overrides)


def gymnasium_env(name: str, *, task_in_obs: bool = False, **overrides):
    """``name`` as a ``gymnasium.Env``
    (:func:`hip_jax.interfaces.gymnasium_interface.gymnasium_env`)."""
    from hip_jax.interfaces import gymnasium_interface

    return gymnasium_interface.gymnasium_env(name, task_in_obs=task_in_obs, **overrides)


__all__ = ["brax_env", "gymnasium_env", "gymnasium_vector_env"]
