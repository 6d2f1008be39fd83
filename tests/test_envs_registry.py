"""The environment registry (hip_jax.envs.registry): names, sizes, dispatch to the locomotion
robots and DMC, and bad input rejected before any model is built."""

import numpy as np
import pytest

from hip_jax import envs
from hip_jax.envs import dmc, locomotion, registry
from hip_jax.envs.perturbations import FAMILIES


@pytest.mark.parametrize("kwargs, match", [
    ({"name": "ant"}, "unknown environment 'ant'.*halfcheetah"),
    ({"perturbations": ("gravity",), "schedule": "inter"}, "'gravity'.*wind"),
    ({"perturbations": ("wind", "wind"), "schedule": "inter"}, "more than once"),
    ({"perturbations": ("wind",), "schedule": "often"}, "'often'.*intra"),
    ({"perturbations": ("wind",)}, "schedule='inter'"),
    ({"schedule": "intra", "period": 0}, "period=0"),
    ({"schedule": "intra", "period": -3}, "period=-3"),
    ({"schedule": "intra", "period": 2.5}, "period=2.5"),
    ({"perturbations": ("wind",), "schedule": "inter", "wind": (5.0, -5.0)}, "low 5.0 > high"),
    ({"perturbations": ("mass",), "schedule": "inter", "mass": (0.0, 2.0)}, "must be > 0"),
    ({"perturbations": ("friction",), "schedule": "inter", "friction": (-1, 1)}, "> 0"),
    ({"perturbations": ("joint",), "schedule": "inter", "joint": 3.0}, "pair"),
    ({"perturbations": ("joint",), "schedule": "inter", "joint": (0, np.inf)}, "finite"),
    ({"perturbations": ("joint",), "schedule": "inter", "wind": (0, 1)}, "'wind' is not in"),
    ({"perturbations": ("mass",), "schedule": "inter", "gust": (0, 1)}, "'gust'.*mass_subset"),
    ({"perturbations": ("mass",), "schedule": "inter", "mass_subset": "few"}, "'few'"),
    ({"episode_length": 0}, "episode_length=0"),
])
def test_bad_input_raises_before_building(monkeypatch, kwargs, match):
    """Each bad value raises ValueError naming it, before any model is loaded."""
    def forbidden(*a, **k):
        raise AssertionError("a model was built before the input was validated")

    monkeypatch.setattr(locomotion, "LocomotionEnv", forbidden)
    kwargs = {"name": "halfcheetah", **kwargs}
    with pytest.raises(ValueError, match=match):
        envs.make(kwargs.pop("name"), **kwargs)


def test_registry_names_and_sizes():
    assert set(envs.names()) >= {"halfcheetah", "hopper", "walker2d"}
    env = envs.make("walker2d", ("target_velocity", "friction"), "intra", period=50)
    assert env.perturbations.families == ("friction", "target_velocity")  # canonical order
    assert env.task_size == 3 and env.config.period == 50
    full = envs.make("halfcheetah", tuple(reversed(FAMILIES)), "inter")
    # wind 7 bodies x 3, joint 6, actuator 6, mass 7, friction 2 feet, target velocity 1
    assert full.task_size == 21 + 6 + 6 + 7 + 2 + 1
    assert list(full.perturbations.task_slices) == list(FAMILIES)
    np.testing.assert_allclose(full.perturbations.nominal_friction, [0.4, 0.4])
    np.testing.assert_allclose(envs.make("hopper", "friction", "inter")
                               .perturbations.nominal_friction, [2.0])
    np.testing.assert_allclose(env.perturbations.nominal_friction, [1.9, 1.9])


def test_registry_dispatches_to_dmc(monkeypatch):
    """DMC names are listed after the robots and built by hip_jax.envs.dmc, with only the
    arguments that differ from the defaults forwarded."""
    assert envs.names() == tuple(locomotion.ROBOTS) + dmc.names()
    calls = []
    monkeypatch.setattr(registry.dmc, "make",
                        lambda name, **kw: calls.append((name, kw)) or "env")
    assert envs.make("cheetah_run", episode_length=10) == "env"
    assert envs.make("walker_4", period=50) == "env"
    assert calls == [("cheetah_run", {"episode_length": 10}), ("walker_4", {"period": 50})]
    with pytest.raises(ValueError, match="unknown environment 'fake_task'"):
        envs.make("fake_task")
