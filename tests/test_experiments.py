"""The experiment registry, presets and overrides: no compilation needed."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from hip_jax import experiments
from hip_jax.config import AgentConfig
from hip_jax.training.trainer import Trainer

README = Path(__file__).resolve().parents[1] / "README.md"

PAPER = [  # the paper's experiments that must be there by name
    "halfcheetah_joint_inter", "halfcheetah_joint_intra", "hopper_mass_inter",
    "hopper_mass_intra", "halfcheetah_wind_inter", "halfcheetah_wind_intra",
    "halfcheetah_actuator_inter", "halfcheetah_actuator_intra", "walker2d_friction_inter",
    "walker2d_friction_intra", "halfcheetah_target_velocity_inter",
    "hopper_target_velocity_inter", "walker2d_target_velocity_inter",
    "halfcheetah_target_velocity_intra", "halfcheetah_target_velocity_intra_p300",
    "halfcheetah_target_velocity_intra_p500", "halfcheetah_target_velocity_inter_rscale10",
    "halfcheetah_wind+target_velocity_inter", "halfcheetah_wind+joint_inter",
    "cheetah_4", "cheetah_10", "walker_4", "walker_8", "cup_2", "pendulum_2",
]


def test_the_papers_experiments_are_registered_and_documented():
    names = experiments.names()
    readme = README.read_text()
    for name in PAPER:
        assert name in names
    for name in names:
        assert f"`{name}`" in readme, f"{name} missing from the README's experiment table"


def test_the_registry_is_package_data_and_HIP_JAX_EXPERIMENTS_replaces_it(tmp_path, monkeypatch):
    """Without the variable the registry is the package's own folder (what a wheel ships, see
    test_package.py); with it, the named folder's files are the whole registry."""
    monkeypatch.delenv("HIP_JAX_EXPERIMENTS", raising=False)
    assert experiments.experiments_dir() == Path(experiments.__file__).parent
    assert {p.name for p in experiments.experiments_dir().glob("*.toml")} == {
        "paper.toml", "dmc.toml", "studies.toml"}
    (tmp_path / "mine.toml").write_text(
        '[my_cheetah]\ndescription = "d"\npaper = "p"\nenv = "halfcheetah"\n')
    monkeypatch.setenv("HIP_JAX_EXPERIMENTS", str(tmp_path))
    assert experiments.names() == ["my_cheetah"]
    assert experiments.build("my_cheetah", "vanilla", "tiny").env.name == "halfcheetah"
    monkeypatch.setenv("HIP_JAX_EXPERIMENTS", str(tmp_path / "empty"))
    with pytest.raises(ValueError, match="no experiment files"):
        experiments.names()


@pytest.mark.parametrize("name", experiments.names())
def test_every_entry_builds_a_valid_config_and_environment(name):
    exp = experiments.get(name)
    assert exp.description and exp.paper
    for agent in exp.agents:
        for preset in experiments.PRESETS:
            config = experiments.build(name, agent, preset)
            assert config.agent.task_source == experiments.AGENTS[agent]
    trainer = Trainer(experiments.build(name, exp.agents[-1], "paper"))  # builds the env
    env = trainer.env
    if exp.config.env.perturbations or name.split("_")[-1].isdigit():
        assert env.task_size > 0
    else:
        assert env.task_size == 0 and "oracle" not in exp.agents
    # The paper's budgets and target networks (Appendix B.3).
    dmc = name.split("_")[0] in ("cheetah", "walker", "cup", "pendulum")
    if dmc and env.task_size:
        assert exp.config.train.env_steps == 5_000_000
        assert exp.config.agent.target_update == "hard"
    elif not dmc:
        assert exp.config.train.env_steps == 1_000_000
        assert exp.config.agent.target_update == "soft"


def test_entries_fix_what_the_paper_gives():
    c = experiments.get("hopper_mass_intra").config
    assert (c.env.name, c.env.perturbations, c.env.schedule, c.env.period) == \
        ("hopper", ("mass",), "intra", 200)
    assert experiments.get("halfcheetah_target_velocity_intra_p500").config.env.period == 500
    vanilla = experiments.get("halfcheetah_target_velocity_inter_rscale10")
    assert vanilla.agents == ("vanilla",) and vanilla.config.agent.reward_loss_scale == 10.0
    assert experiments.get("halfcheetah_wind+joint_inter").config.env.perturbations == \
        ("wind", "joint")
    # Presets change sizes and budget, never what the experiment is.
    paper = experiments.build("hopper_mass_intra", "hip", "paper")
    tiny = experiments.build("hopper_mass_intra", "hip", "tiny")
    # the paper's agent, with the continuation model that the registry turns on for the robots
    # that fall (results/pcont-per-robot/)
    assert paper.env == tiny.env and paper.agent == AgentConfig(task_source="inferred", pcont=True)
    for name in experiments.names():
        cfg = experiments.get(name).config
        assert cfg.agent.pcont == (cfg.env.name in ("hopper", "walker2d")), name
    forget = experiments.build("halfcheetah_target_velocity_intra_forget", "hip", "tiny")
    assert forget.agent.task_forgetting == 0.9


def test_overrides_parse_every_field_type():
    c = experiments.build("hopper_mass_intra", "oracle", "tiny", [
        "agent.model_lr=3e-4", "horizon=7", "train.context_warmup=false",
        "env.perturbations=mass+target_velocity", "env.ranges=mass:0.5:1.5,target_velocity:-1:1",
        "agent.target_update=hard", "period=50"])
    assert c.agent.model_lr == 3e-4 and c.agent.horizon == 7 and not c.train.context_warmup
    assert c.env.perturbations == ("mass", "target_velocity") and c.env.period == 50
    assert dict(c.env.ranges) == {"mass": (0.5, 1.5), "target_velocity": (-1.0, 1.0)}
    assert c.agent.target_update == "hard" and c.agent.task_source == "oracle"
    assert dataclasses.replace(c) == c  # frozen, comparable


@pytest.mark.parametrize("overrides, needle", [
    (["nonsense"], "key=value"),
    (["agent.horizon=1.5"], "integer"),
    (["agent.target_update=sometimes"], "soft"),
    (["env.ranges=mass:3:1"], "low <= high"),
    (["train.context_warmup=maybe"], "true or false"),
    (["discount=2"], "(0, 1]"),
    (["bogus.field=1"], "env"),
    (["train.seed_steps=0"], "TrainConfig.seed_steps=0 is invalid: allowed an integer >= 1"),
    (["train.epoch_steps=-5"], "TrainConfig.epoch_steps=-5 is invalid: allowed an integer >= 0"),
    (["train.replay_steps=many"], "train.replay_steps='many' is invalid: allowed an integer"),
    (["train.seed_episodes=5"], "unknown field 'train.seed_episodes'"),
])
def test_bad_overrides_name_the_value_and_what_is_allowed(overrides, needle):
    with pytest.raises(ValueError, match=None) as err:
        experiments.build("hopper_mass_intra", "hip", "tiny", overrides)
    assert needle in str(err.value)


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(ValueError, match="hopper_mass_intra"):
        experiments.get("hopper_mass_intar")
    with pytest.raises(ValueError, match="vanilla"):
        experiments.build("hopper_mass_intra", "ppo")
    with pytest.raises(ValueError, match="oracle"):  # no task vector to give an oracle
        Trainer(experiments.build("halfcheetah", "oracle", "tiny"))
    with pytest.raises(ValueError, match=r"replay_steps=8 is invalid: allowed 0 or at least "
                                         r"agent.seq_len \(16\)"):
        Trainer(experiments.build("hopper", "hip", "tiny", ["train.replay_steps=8"]))
