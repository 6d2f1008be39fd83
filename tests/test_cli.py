"""The commands in-process (``python -m hip_jax.run``, ``python -m hip_jax.sweep``): bad input
exits with code 2 and a message naming what is allowed, before a run starts (nothing
compiled); ``--list`` lists every experiment."""

import pytest

from hip_jax import run, sweep
from hip_jax.training import runner

EXP = "pendulum_2"


@pytest.mark.parametrize("args, needle", [
    (("hip_jax.run", "--exp", "hopper_mas_intra"), "hopper_mass_intra"),
    (("hip_jax.run", "--exp", EXP, "--agent", "dreamer"), "vanilla"),
    (("hip_jax.run", "--exp", EXP, "--preset", "huge"), "smoke"),
    (("hip_jax.run", "--exp", EXP, "agent.model_l=1"), "model_lr"),
    (("hip_jax.run", "--exp", EXP, "agent.horizon=-3"), "horizon"),
    (("hip_jax.run", "--exp", EXP, "train.episode_length=5000"), "episode_length"),
    (("hip_jax.run", "--exp", "hopper_mass_intra", "env.schedule=weekly"), "intra"),
    (("hip_jax.run", "--exp", EXP, "--seeds", "0"), "--seeds=0"),
    (("hip_jax.sweep", "--exp", EXP, "--agents", "hip,ppo"), "oracle"),
])
def test_cli_rejects_bad_input_before_compiling(args, needle, capsys, monkeypatch):
    def forbidden(*a, **k):
        raise AssertionError("a run started before the input was rejected")

    monkeypatch.setattr(runner.Run, "execute", forbidden)  # where anything compiles
    command = {"hip_jax.run": run, "hip_jax.sweep": sweep}[args[0]]
    with pytest.raises(SystemExit) as exit_:
        command.main(list(args[1:]))
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.startswith("error: ") and needle in err, err


def test_cli_lists_every_experiment(capsys):
    assert run.main(["--list"]) == 0
    out = capsys.readouterr().out
    for name in ("hopper_mass_intra", "halfcheetah_target_velocity_inter",
                 "walker2d_friction_inter", "cheetah_4", "halfcheetah_wind+target_velocity_inter"):
        assert name in out
