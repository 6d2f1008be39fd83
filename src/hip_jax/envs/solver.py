"""MuJoCo solver options of an environment, set on its ``MjModel`` before ``mjx.put_model``.

Every environment of ``hip_jax.envs.make`` accepts the keywords

* ``solver_iterations``: ``opt.iterations``, the constraint solver's iterations (an int >= 1);
* ``ls_iterations``: ``opt.ls_iterations``, line-search iterations per solver iteration (an int
  >= 1; under ``vmap`` MJX runs all of them at every solver iteration, the ``lax.cond`` of its
  line search becoming a select);
* ``eulerdamp``: ``True`` (MuJoCo's default, the setting of every model file used here) integrates
  joint damping implicitly in the Euler integrator; ``False`` sets ``mjDSBL_EULERDAMP``. Only the
  Euler integrator reads the flag (RK4 models are unchanged by it).

0 for either count keeps the environment's default (``SOLVER_DEFAULTS`` of
:mod:`hip_jax.envs.locomotion`; for DMC the model file's, MuJoCo's 100/50).
"""

from __future__ import annotations

import mujoco
import numpy as np

from hip_jax.checks import check_int

KEYWORDS = ("solver_iterations", "ls_iterations", "eulerdamp")


def check(solver_iterations=0, ls_iterations=0, eulerdamp=True) -> None:
    """``ValueError`` naming the option unless both counts are ints >= 0 and eulerdamp a bool."""
    for option, value in (("solver_iterations", solver_iterations),
                          ("ls_iterations", ls_iterations)):
        check_int(option, value, 0, "an integer >= 1, or 0 for the environment's default")
    if not isinstance(eulerdamp, (bool, np.bool_)):
        raise ValueError(f"eulerdamp={eulerdamp!r}: expected True (MuJoCo's implicit joint damping "
                         "in the Euler integrator, the model files' setting) or False")


def apply(mj_model, solver_iterations=0, ls_iterations=0, eulerdamp=True) -> None:
    """Writes the options into ``mj_model.opt`` (in place); a count of 0 leaves the model's."""
    check(solver_iterations, ls_iterations, eulerdamp)
    if solver_iterations:
        mj_model.opt.iterations = int(solver_iterations)
    if ls_iterations:
        mj_model.opt.ls_iterations = int(ls_iterations)
    bit = int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    if eulerdamp:
        mj_model.opt.disableflags &= ~bit
    else:
        mj_model.opt.disableflags |= bit
