"""MuJoCo solver options of ``envs.make`` and ``EnvConfig``: they reach the model, bad values are
refused naming the option. Nothing is compiled here: that the robots' default settings
(``locomotion.SOLVER_DEFAULTS``) keep the Gymnasium v5 equivalence is
``test_envs_locomotion.py::test_matches_gymnasium_v5``, which runs ``envs.make(name)``."""

import dataclasses

import mujoco
import pytest

from hip_jax import envs
from hip_jax.config import Config, EnvConfig
from hip_jax.envs import locomotion
from hip_jax.experiments import apply_overrides

EULERDAMP = int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)


def _opt(model):
    return int(model.opt.iterations), int(model.opt.ls_iterations), int(model.opt.disableflags)


@pytest.mark.parametrize("name", ["halfcheetah", "hopper", "walker2d"])
def test_defaults_and_options_reach_the_model(name):
    iters, ls = locomotion.SOLVER_DEFAULTS[name]
    env = envs.make(name)
    assert _opt(env.mj_model) == _opt(env.mjx_model) == (iters, ls, 0)
    gym = envs.make(name, solver_iterations=100, ls_iterations=50)  # Gymnasium's exact setting
    assert _opt(gym.mjx_model) == (*locomotion.GYMNASIUM_SOLVER, 0)
    env = envs.make(name, envs.FAMILIES, "inter", solver_iterations=7, ls_iterations=3,
                    eulerdamp=False)
    assert _opt(env.mj_model) == _opt(env.mjx_model) == (7, 3, EULERDAMP)
    assert _opt(env.model(env.nominal_params())) == (7, 3, EULERDAMP)  # perturbed models too
    assert "solver=7/3" in repr(env)
    # 0 keeps the default of that count only
    assert _opt(envs.make(name, solver_iterations=5).mjx_model)[:2] == (5, ls)
    assert _opt(envs.make(name, ls_iterations=6).mjx_model)[:2] == (iters, 6)


def test_dmc_solver_options():
    env = envs.make("cheetah_run", solver_iterations=4, ls_iterations=8, eulerdamp=False)
    assert _opt(env.mj_model) == _opt(env.model) == (4, 8, EULERDAMP)
    assert _opt(envs.make("cheetah_run").model) == (100, 50, 0)  # the model file's
    with pytest.raises(ValueError, match="ls_iterations"):
        envs.make("walker_walk", ls_iterations=-1)


@pytest.mark.parametrize("name", ["hopper", "cup_catch"])
@pytest.mark.parametrize("option, value", [
    ("solver_iterations", -1), ("solver_iterations", 2.0), ("solver_iterations", True),
    ("solver_iterations", "4"), ("ls_iterations", -3), ("ls_iterations", None),
    ("eulerdamp", 1), ("eulerdamp", "no"), ("eulerdamp", None),
])
def test_bad_solver_option_raises_naming_it(name, option, value):
    # the integer options in the one validator's wording (checks.check_int), eulerdamp its own
    with pytest.raises(ValueError, match=rf"^{option}={value!r}(: expected| is invalid: allowed)"):
        envs.make(name, **{option: value})


def test_env_config_solver_fields():
    cfg = EnvConfig()
    assert (cfg.solver_iterations, cfg.ls_iterations, cfg.eulerdamp) == (0, 0, True)
    cfg = EnvConfig(solver_iterations=4, ls_iterations=8, eulerdamp=False)
    config = Config(env=cfg)
    assert Config.from_dict(config.to_dict()) == config
    over = apply_overrides(Config(), ["solver_iterations=4", "env.ls_iterations=8",
                                      "eulerdamp=false"])
    assert over.env == cfg
    for field, value in [("solver_iterations", -1), ("solver_iterations", 1.0),
                         ("ls_iterations", True), ("ls_iterations", "8"), ("eulerdamp", 0),
                         ("eulerdamp", "off")]:
        with pytest.raises(ValueError, match=rf"EnvConfig\.{field}=.* is invalid: allowed"):
            dataclasses.replace(EnvConfig(), **{field: value})
    # what the trainer forwards: the fields under the keywords of envs.make
    env = envs.make(cfg.name, solver_iterations=cfg.solver_iterations,
                    ls_iterations=cfg.ls_iterations, eulerdamp=cfg.eulerdamp)
    assert _opt(env.mjx_model) == (4, 8, EULERDAMP)


def test_documented_settings():
    """The defaults are not among the documented faster settings, which all exceed the test's
    1e-4, and 100/50 stays Gymnasium's."""
    assert locomotion.GYMNASIUM_SOLVER == (100, 50)
    for name, default in locomotion.SOLVER_DEFAULTS.items():
        assert min(default) >= 1
        fast = locomotion.SOLVER_FAST[name]
        assert default not in fast and all(dev > 1e-4 for dev in fast.values())
