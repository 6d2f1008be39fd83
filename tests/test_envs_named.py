"""Environments by name for outside code (``hip_jax.interfaces.named``): every name resolves,
Python values and the command line's text give the same environment, bad overrides raise the command
line's messages. Nothing here compiles."""

import pytest

from hip_jax import envs, experiments, interfaces
from hip_jax.cli import run
from hip_jax.config import EnvConfig
from hip_jax.interfaces import named

PAIR = "halfcheetah_target_velocity_pair_inter"


def test_every_environment_and_experiment_name_resolves():
    both = set(envs.names()) & set(experiments.names())
    assert {"halfcheetah", "cheetah_4"} <= both
    for name in (*envs.names(), *experiments.names()):
        env, episode_length = named.config(name)
        assert episode_length == 0 and env.name in envs.names()
    for name in both:  # environment names are looked up first: the entries must agree
        entry = experiments.get(name).config.env
        assert named.config(name)[0] == EnvConfig(name=name, action_repeat=entry.action_repeat)
        assert entry.perturbations == () and entry.schedule == "none"
    env, episode_length = named.config(PAIR, episode_length=500)
    assert (env.name, env.perturbations, env.schedule, env.levels) == (
        "halfcheetah", ("target_velocity",), "inter", 2)
    assert env.ranges == (("target_velocity", (0.0, 2.0)),) and episode_length == 500
    assert envs.registry.options(env) == dict(
        target_velocity=(0.0, 2.0), perturbations=("target_velocity",), schedule="inter",
        period=200, levels=2)
    # the one constructor from a config, the trainer's too
    assert envs.from_config(env, episode_length).episode_length == 500
    assert envs.from_config(env).episode_length == 1000


def test_python_values_and_command_line_text_are_the_same_overrides():
    values = named.config("hopper", perturbations=("mass", "wind"), schedule="intra", period=50,
                          ranges={"mass": (0.5, 2), "wind": (-5, 5.5)}, eulerdamp=False,
                          solver_iterations=10, episode_length=300)
    texts = named.config("hopper", perturbations="mass,wind", schedule="intra", period="50",
                         ranges="mass:0.5:2,wind:-5:5.5", eulerdamp="false",
                         **{"env.solver_iterations": "10", "train.episode_length": "300"})
    assert values == texts
    assert values[0].ranges == (("mass", (0.5, 2.0)), ("wind", (-5.0, 5.5)))


BAD = [
    ("bogus", "1"),                       # unknown key
    ("period", "x"),                      # not an integer
    ("period", "0"),                      # out of range (EnvConfig)
    ("eulerdamp", "maybe"),
    ("schedule", "sometimes"),
    ("ranges", "wind:-5:5"),              # a family the entry does not perturb (envs.make)
    ("ranges", "target_velocity:3:1"),    # low > high
    ("levels", "1"),
    ("episode_length", "2000"),           # longer than the environment's 1000 (the trainer)
]


@pytest.mark.parametrize("key,text", BAD)
def test_bad_overrides_raise_the_command_lines_message(key, text, capsys, tmp_path):
    with pytest.raises(ValueError) as lib:
        named.make(PAIR, **{key: text})
    with pytest.raises(SystemExit) as cli:
        run.main(["--exp", PAIR, "--out", str(tmp_path / "run"), f"{key}={text}"])
    assert cli.value.code == 2
    assert capsys.readouterr().err.strip() == f"error: {lib.value}"
    assert not (tmp_path / "run").exists()


def test_options_that_are_not_the_environments_are_refused():
    with pytest.raises(ValueError, match="action repeat belongs to the training loop's wrapper"):
        named.config(PAIR, action_repeat=2)
    with pytest.raises(ValueError, match="model_lr=0.001 is not an environment option"):
        named.config(PAIR, model_lr=1e-3)
    with pytest.raises(ValueError, match="unknown environment or experiment 'nope'"):
        named.config("nope")
    for build in (interfaces.brax_env, interfaces.gymnasium_env):  # they pass them through
        with pytest.raises(ValueError, match="unknown config field 'bogus'"):
            build(PAIR, bogus=1)
    with pytest.raises(ValueError, match="num_envs=0 is invalid"):
        interfaces.gymnasium_vector_env(PAIR, 0)
