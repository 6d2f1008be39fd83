"""The commands in-process (``python -m hip_jax.run``, ``python -m hip_jax.sweep``): bad input
exits with code 2 and a message naming what is allowed, before a run starts (nothing
compiled), for the listed cases and for random ones (hypothesis); a run folder that is in use,
cannot be created or cannot be written is refused the same way; ``--list`` lists every
experiment; ``evaluate``, ``plot`` and ``latents`` refuse ``--opt=--`` as ``run`` does."""

import dataclasses
import os
import socket
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from hip_jax import experiments
from hip_jax.cli import evaluate, latents, plot, run, sweep
from hip_jax.config import AgentConfig, EnvConfig, TrainConfig
from hip_jax.runs import run_lock, runner

EXP = "pendulum_2"


def _forbid_runs(monkeypatch):
    def forbidden(*a, **k):
        raise AssertionError("a run started before the input was rejected")

    monkeypatch.setattr(runner.Run, "execute", forbidden)  # where anything compiles


@pytest.mark.parametrize("args, needle", [
    (("hip_jax.run", "--exp", "hopper_mas_intra"), "hopper_mass_intra"),
    (("hip_jax.run", "--exp", EXP, "--agent", "dreamer"), "vanilla"),
    (("hip_jax.run", "--exp", EXP, "--preset", "huge"), "smoke"),
    (("hip_jax.run", "--exp", EXP, "agent.model_l=1"), "model_lr"),
    (("hip_jax.run", "--exp", EXP, "agent.horizon=-3"), "horizon"),
    (("hip_jax.run", "--exp", EXP, "train.episode_length=5000"), "episode_length"),
    (("hip_jax.run", "--exp", "hopper_mass_intra", "env.schedule=weekly"), "intra"),
    (("hip_jax.run", "--exp", EXP, "--seeds", "0"), "--seeds=0"),
    (("hip_jax.run", "--exp", EXP, "train.keep_checkpoints=1"), "keep_checkpoints"),
    (("hip_jax.sweep", "--exp", EXP, "--agents", "hip,ppo"), "oracle"),
])
def test_cli_rejects_bad_input_before_compiling(args, needle, capsys, monkeypatch):
    _forbid_runs(monkeypatch)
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


# ---------------------------------------------------------------------------- the run folder
def _unwritable(tmp_path):
    """An existing folder this process cannot write: read-only by mode, or, for root (whom
    modes do not stop), /proc."""
    if os.geteuid() == 0:
        return "/proc"
    os.chmod(tmp_path, 0o555)
    return str(tmp_path)


@pytest.mark.parametrize("case", ["in_use", "uncreatable", "unwritable"])
def test_a_run_folder_that_cannot_be_used_is_refused_before_compiling(case, tmp_path, capsys,
                                                                       monkeypatch):
    def forbidden(*a, **k):
        raise AssertionError("the run went on to compile")

    monkeypatch.setattr(runner.Run, "_execute", forbidden)
    holder = None
    if case == "in_use":  # a live process of this host holds the folder
        holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
        lock = run_lock.acquire(tmp_path)
        record = (tmp_path / run_lock.LOCK).read_text().replace(
            f'"pid": {os.getpid()}', f'"pid": {holder.pid}')
        lock.release()
        (tmp_path / run_lock.LOCK).write_text(record.replace('"started_at": ', '"x": '))
        out, needle = str(tmp_path), f"in use by pid {holder.pid} on host {socket.gethostname()}"
    elif case == "uncreatable":  # a path below a file
        (tmp_path / "file").write_text("")
        out, needle = str(tmp_path / "file" / "run"), "cannot be created"
    else:
        out, needle = _unwritable(tmp_path), "is not writable"
    try:
        with pytest.raises(SystemExit) as exit_:
            run.main(["--exp", EXP, "--preset", "tiny", "--seeds", "2", "--out", out,
                      "--no-progress"])
    finally:
        if holder is not None:
            holder.kill()
            holder.wait()
        os.chmod(tmp_path, 0o755)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.startswith("error: run folder ") and needle in err, err
    assert out in err and "Traceback" not in err
    if case == "in_use":  # the holder's lock is left alone
        assert str(holder.pid) in (tmp_path / run_lock.LOCK).read_text()


# --------------------------------------------------------------- random input (hypothesis)
FIELDS = {s: [f.name for f in dataclasses.fields(c)]
          for s, c in (("env", EnvConfig), ("agent", AgentConfig), ("train", TrainConfig))}
KEYS = [f"{s}.{f}" for s, names in FIELDS.items() for f in names] + sorted(
    {f for names in FIELDS.values() for f in names})
# values that are wrong for most fields: words, signs, huge and non-finite numbers, empties
VALUES = st.one_of(st.sampled_from(["", "-1", "0", "1e400", "nan", "-inf", "x", "1.5", "true",
                                    "10" * 30, "none", "1_0", ",", "a:b:c", "a:1"]),
                   st.integers(-10**20, -1).map(str), st.text(max_size=12))
NAMES = st.text(st.characters(codec="utf-8", exclude_characters="=\x00"), min_size=1,
                max_size=16)
PROPERTY = settings(max_examples=200, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


class _Accepted(Exception):
    """The input was valid: the run would start now."""


def _outcome(argv, capsys, monkeypatch, command=run):
    """``"accepted"`` for valid input (Run.execute reached, nothing run), else the stderr of a
    SystemExit(2) (any other exception, a traceback, fails the test)."""
    def accepted(*a, **k):
        raise _Accepted

    monkeypatch.setattr(runner.Run, "execute", accepted)
    capsys.readouterr()
    try:
        command.main(argv)
    except _Accepted:
        return "accepted"
    except SystemExit as exit_:
        err = capsys.readouterr().err
        assert exit_.code == 2, (argv, exit_.code, err)
        assert "error: " in err and "Traceback" not in err, (argv, err)
        return err
    raise AssertionError(f"{argv}: neither accepted nor refused")


def _named(name: str, err: str) -> bool:
    return name in err or repr(name)[1:-1] in err


@PROPERTY
@given(key=st.sampled_from(KEYS), value=VALUES)
def test_random_override_values_are_accepted_or_refused_naming_the_field(key, value, capsys,
                                                                          monkeypatch):
    err = _outcome(["--exp", EXP, "--preset", "tiny", f"{key}={value}"], capsys, monkeypatch)
    if err != "accepted":
        assert _named(key.rsplit(".", 1)[-1], err) or "ranges" in err or "ambiguous" in err, err


@PROPERTY
@given(section=st.sampled_from(["agent.", "train.", "env.", "", "model.", "."]), name=NAMES)
def test_random_override_names_are_refused_naming_them(section, name, capsys, monkeypatch):
    key = section + name
    fields = FIELDS.get(section.rstrip("."), sorted({f for v in FIELDS.values() for f in v}))
    if name.strip() in fields or key.strip() in KEYS or key.startswith("-"):
        return  # a real field, or an option (argparse takes --pre=1 for --preset=1)
    err = _outcome(["--exp", EXP, "--preset", "tiny", f"{key}=1"], capsys, monkeypatch)
    assert err != "accepted" and (_named(key.strip(), err) or _named(name, err)), (key, err)


def _positive_int(text: str) -> bool:
    try:
        return int(text) > 0
    except ValueError:
        return False


@PROPERTY
@given(option=st.sampled_from(["--exp", "--agent", "--preset", "--seeds"]), value=NAMES,
       sweeping=st.booleans())
# argparse hands "--opt=--" on as an empty list (found by this test, 2026-12-24)
@example(option="--seeds", value="--", sweeping=True)
@example(option="--seeds", value="--", sweeping=False)
@example(option="--preset", value="--", sweeping=False)
@example(option="--agent", value="--", sweeping=True)
def test_random_experiments_agents_presets_and_seeds_are_refused_naming_them(
        option, value, sweeping, capsys, monkeypatch):
    valid = {"--exp": experiments.names(), "--agent": list(experiments.AGENTS),
             "--preset": list(experiments.PRESETS)}.get(option, [])
    if value in valid or (option == "--seeds" and _positive_int(value)):
        return
    args = {"--exp": EXP, "--preset": "tiny"}
    if sweeping and option == "--agent":
        option = "--agents"
    args[option] = value
    argv = [f"{k}={v}" for k, v in args.items()]
    err = _outcome(argv, capsys, monkeypatch, sweep if sweeping else run)
    if option == "--agents" and any(value.split(",")) and all(
            a in experiments.AGENTS for a in value.split(",") if a):
        return  # a valid list of agents
    assert err != "accepted", argv
    assert _named(value, err) or option in err, (argv, err)


@pytest.mark.parametrize("command, option", [
    *((evaluate, o) for o in ("--tasks", "--episodes", "--seeds", "--out")),
    *((plot, o) for o in ("--out", "--reps", "--seed", "--title", "--at-step")),
    *((latents, o) for o in ("--seed", "--out", "--perplexity", "--max-points", "--threads")),
])
def test_the_other_commands_refuse_an_option_given_the_end_of_options_marker(
        command, option, tmp_path, capsys, monkeypatch):
    """argparse hands ``--episodes=--`` on as ``[]`` (evaluate's ended in a ``TypeError``,
    the paths passed as unset): every command refuses it naming the option, before it reads the
    folder (which does not exist here)."""
    _forbid_runs(monkeypatch)
    with pytest.raises(SystemExit) as exit_:
        command.main([str(tmp_path / "none"), f"{option}=--"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and f"{option}='--' is invalid" in err, err

