"""MJX solver settings: one-step deviation from Gymnasium v5 and the CPU time of an env step.

    python benchmarks/solver_deviation.py [--robots halfcheetah,hopper,walker2d]
        [--settings 100/50,20/10,10/10,4/8,2/4,1/4,4/8/noeulerdamp] [--episodes 2]
        [--states 200] [--batches 1,64] [--timing-steps 20] [--compile-workers 2] [--out FILE]

States: ``--episodes`` random-action episodes (uniform actions in [-1, 1], seeds 0, 1, ...) of
Gymnasium's ``HalfCheetah-v5`` / ``Hopper-v5`` / ``Walker2d-v5`` (C MuJoCo, float64, the model's
100 solver and 50 line-search iterations), ``--states`` steps each (after a termination the
episode goes on from a fresh reset); episode 0 with 200 states is exactly the trajectory of
``tests/test_envs_locomotion.py::test_matches_gymnasium_v5`` (reset with seed 0, actions from
``np.random.default_rng(0)``, unseeded resets after terminations). From every visited state
(qpos, qvel and Gymnasium's ``qacc_warmstart``), with the same action, one environment step
(``frame_skip`` physics steps) is taken by Gymnasium and by ``hip_jax.envs.make(robot,
solver_iterations=I, ls_iterations=L, eulerdamp=...)`` in float64, as that test does. The table
gives the max and median over the states of the largest absolute deviation of the next
observation, the same for the next ``qvel`` (unclipped), the largest deviation of the reward and
of ``x_velocity``, and the number of states whose termination differs. The test requires obs,
reward and x_velocity within 1e-4 and the same terminations ("test" column). "cold" repeats the
obs deviation with ``qacc_warmstart = 0`` (the solver started from the better of zero and the
smooth acceleration; in training the warm start is MJX's own previous ``qacc``).

Settings are ``ITERS/LS`` (``opt.iterations`` / ``opt.ls_iterations``), with ``/noeulerdamp``
to also disable MuJoCo's implicit Euler damping (HalfCheetah only: Hopper and Walker2d integrate
with RK4, which ignores the flag, so the setting is skipped for them).

Timing: ``jax.jit(jax.vmap(env.step))`` in float32 (what training runs) for each batch of
``--batches``, stepped ``--timing-steps`` times from reset states with random actions after 3
warm-up calls; the median milliseconds per call (at batch 1 much of it the fixed cost of a call;
``env_throughput.py --solver`` times scans of steps). Every program (one float64 deviation program
and one per batch per setting) is compiled first, ``--compile-workers`` at once; the JAX
persistent compilation cache makes reruns fast. Prints a markdown table; ``--out FILE`` also
writes it to FILE (overwritten; RESULTS.md's section is edited by hand).
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from _common import commit, compile_all, parse_solver_settings, solver_label, solver_options
from mujoco import mjx

import hip_jax
from hip_jax import envs
from hip_jax.envs.base import State
from hip_jax.envs.locomotion import ROBOTS

GYM_IDS = {"halfcheetah": "HalfCheetah-v5", "hopper": "Hopper-v5", "walker2d": "Walker2d-v5"}
DEFAULT_SETTINGS = "100/50,20/10,10/10,4/8,2/4,1/4,4/8/noeulerdamp"
TOLERANCE = 1e-4  # test_matches_gymnasium_v5
enable_x64 = jax.enable_x64 if hasattr(jax, "enable_x64") else jax.experimental.enable_x64


def gym_states(robot: str, episodes: int, states: int) -> dict:
    """The visited states, actions and Gymnasium's results of ``episodes`` random episodes."""
    import gymnasium

    genv = gymnasium.make(GYM_IDS[robot])
    u = genv.unwrapped
    rec = {k: [] for k in ("qpos", "qvel", "warm", "action", "obs", "reward", "term", "x_vel",
                           "next_qvel")}
    for ep in range(episodes):
        genv.reset(seed=ep)
        rng = np.random.default_rng(ep)
        for _ in range(states):
            rec["qpos"].append(u.data.qpos.copy())
            rec["qvel"].append(u.data.qvel.copy())
            rec["warm"].append(u.data.qacc_warmstart.copy())
            action = rng.uniform(-1.0, 1.0, u.model.nu)
            obs, reward, term, trunc, info = genv.step(action)
            rec["action"].append(action)
            rec["obs"].append(obs)
            rec["reward"].append(reward)
            rec["term"].append(float(term))
            rec["x_vel"].append(info["x_velocity"])
            rec["next_qvel"].append(u.data.qvel.copy())
            if term or trunc:
                genv.reset()
    genv.close()
    return {k: np.asarray(v, np.float64) for k, v in rec.items()}


def deviation_program(env, ref: dict):
    """The lowered float64 program stepping every recorded state once (call inside x64)."""
    data0 = mjx.make_data(env.mjx_model)

    def one(qpos, qvel, warm, action):
        z = jnp.zeros((), qpos.dtype)
        data = data0.replace(qpos=qpos, qvel=qvel, qacc_warmstart=warm)
        info = {"task": jnp.zeros((env.task_size,), qpos.dtype), "nan": z, "x_velocity": z}
        state = State(data=data, obs=jnp.zeros((env.observation_size,), qpos.dtype), reward=z,
                      done=z, truncated=z, step=jnp.zeros((), jnp.int32), params={},
                      key=jax.random.PRNGKey(0), info=info)
        out = env.step(state, action)
        return (out.obs, out.reward, out.done, out.info["x_velocity"], out.info["nan"],
                out.data.qvel)

    args = [jnp.asarray(ref[k]) for k in ("qpos", "qvel", "warm", "action")]
    return jax.jit(jax.vmap(one)).lower(*args)


def deviations(fn, ref: dict) -> dict:
    """Runs the deviation program with Gymnasium's warm start and with a cold one."""
    out = {}
    for start in ("warm", "cold"):
        warm = ref["warm"] if start == "warm" else np.zeros_like(ref["warm"])
        obs, reward, done, x_vel, nan, qvel = jax.tree.map(np.asarray, fn(
            *[jnp.asarray(a) for a in (ref["qpos"], ref["qvel"], warm, ref["action"])]))
        d_obs = np.abs(obs - ref["obs"]).max(axis=1)
        d_qvel = np.abs(qvel - ref["next_qvel"]).max(axis=1)
        out[start] = dict(
            obs_max=float(d_obs.max()), obs_median=float(np.median(d_obs)),
            qvel_max=float(d_qvel.max()), qvel_median=float(np.median(d_qvel)),
            reward_max=float(np.abs(reward - ref["reward"]).max()),
            x_vel_max=float(np.abs(x_vel - ref["x_vel"]).max()),
            term_mismatch=int(np.sum(done != ref["term"])), nan=int(np.sum(nan)),
        )
    return out


def timing_program(env, batch: int, steps: int):
    """The lowered float32 ``vmap(env.step)`` of ``batch`` environments, its inputs."""
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), batch))
    actions = jax.random.uniform(jax.random.PRNGKey(1), (steps + 3, batch, env.action_size),
                                 minval=-1.0, maxval=1.0)
    return jax.jit(jax.vmap(env.step)).lower(state, actions[0]), (state, actions)


def time_steps(fn, inputs) -> float:
    """Median milliseconds of one call, stepping on from the reset states (3 warm-up calls)."""
    state, actions = inputs
    times = []
    for i, a in enumerate(actions):
        t = time.perf_counter()
        state = jax.block_until_ready(fn(state, a))
        if i >= 3:
            times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def _ints(text: str, what: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values or any(v <= 0 for v in values):
        raise ValueError(f"{what} {text!r}: expected comma-separated ints > 0")
    return values


def _e(x: float) -> str:
    return f"{x:.1e}"


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", default=",".join(ROBOTS))
    p.add_argument("--settings", default=DEFAULT_SETTINGS)
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--states", type=int, default=200, help="steps per episode")
    p.add_argument("--batches", default="1,64", help="timing batch sizes ('' for none)")
    p.add_argument("--timing-steps", type=int, default=20)
    p.add_argument("--compile-workers", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--out", default="-", help="file to write the table to ('-': print only)")
    args = p.parse_args(argv)
    robots = [r for r in args.robots.split(",") if r]
    bad = [r for r in robots if r not in ROBOTS]
    if bad or not robots:
        raise ValueError(f"--robots: unknown {bad}; allowed: {tuple(ROBOTS)}")
    settings = parse_solver_settings(args.settings, "--settings")
    batches = _ints(args.batches, "--batches") if args.batches.strip() else []
    if args.episodes <= 0 or args.states <= 0 or args.timing_steps <= 0:
        raise ValueError("--episodes, --states and --timing-steps must be positive")
    hip_jax.enable_compilation_cache()

    t0 = time.perf_counter()
    refs = {r: gym_states(r, args.episodes, args.states) for r in robots}
    jobs, lowered = [], []  # (robot, setting, "dev" | batch), Lowered
    inputs = {}
    for robot in robots:
        euler = ROBOTS[robot].xml == "half_cheetah.xml"
        for s in settings:
            if not s[2] and not euler:
                continue  # RK4 ignores eulerdamp: the same program as with it
            opts = solver_options(s)
            with enable_x64(True):
                jobs.append((robot, s, "dev"))
                lowered.append(deviation_program(envs.make(robot, **opts), refs[robot]))
            env = envs.make(robot, **opts)
            for b in batches:
                low, inp = timing_program(env, b, args.timing_steps)
                jobs.append((robot, s, b))
                lowered.append(low)
                inputs[(robot, s, b)] = inp
    print(f"{sum(len(r['obs']) for r in refs.values())} Gymnasium states and {len(jobs)} "
          f"programs lowered in {time.perf_counter() - t0:.0f} s", flush=True)
    t1 = time.perf_counter()
    done = compile_all(lowered, args.compile_workers)
    print(f"compiled in {time.perf_counter() - t1:.0f} s on {args.compile_workers} threads "
          f"(longest {max(c for _, c in done):.0f} s)", flush=True)
    results: dict = {}
    for job, (fn, _) in zip(jobs, done, strict=True):
        robot, s, what = job
        if what == "dev":
            with enable_x64(True):
                results[(robot, s)] = deviations(fn, refs[robot])
        else:
            results[(robot, s, what)] = time_steps(fn, inputs[job])
        print(job, results[job if what != "dev" else (robot, s)], flush=True)

    n = {r: len(refs[r]["obs"]) for r in robots}
    cmd = argv if argv is not None else sys.argv[1:]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [
        f"CPU ({os.cpu_count()} cores, {jax.devices()[0].device_kind}), "
        f"{datetime.date.today().isoformat()}, commit {commit()}, JAX {jax.__version__}; "
        f"load average {load:.1f} at the end.",
        "",
        f"`python benchmarks/solver_deviation.py {' '.join(cmd)}`: {args.episodes} episodes x "
        f"{args.states} states per robot "
        f"({', '.join(f'{r} {n[r]}' for r in robots)}). Deviations (float64) of one env step "
        "from Gymnasium v5 from the same state and action: max / median over the states of "
        "max |obs - obs_gym|, the same for qvel, max |reward - reward_gym| and "
        "|x_velocity - x_velocity_gym|, states with a different termination; \"cold\": obs "
        "max with qacc_warmstart = 0; test: all of obs, reward, x_velocity within 1e-4 and no "
        "termination differs (warm). Times: median ms of one jitted `vmap(env.step)` call, "
        "float32.",
        "",
        "| robot | iters/ls | obs max | obs median | qvel max | qvel median | reward max | "
        "x_vel max | term. differ | obs max (cold) | test 1e-4 |"
        + "".join(f" ms, batch {b} |" for b in batches),
        "|---|---|---|---|---|---|---|---|---|---|---|" + "---|" * len(batches),
    ]
    for robot in robots:
        for s in settings:
            if (robot, s) not in results:
                continue
            w, c = results[(robot, s)]["warm"], results[(robot, s)]["cold"]
            ok = (max(w["obs_max"], w["reward_max"], w["x_vel_max"]) < TOLERANCE
                  and w["term_mismatch"] == 0 and w["nan"] == 0)
            cells = [robot, solver_label(s), _e(w["obs_max"]), _e(w["obs_median"]),
                     _e(w["qvel_max"]), _e(w["qvel_median"]), _e(w["reward_max"]),
                     _e(w["x_vel_max"]), str(w["term_mismatch"]), _e(c["obs_max"]),
                     "pass" if ok else "FAIL"]
            cells += [f"{results[(robot, s, b)]:.2f}" for b in batches]
            lines.append("| " + " | ".join(cells) + " |")
    block = "\n".join(lines) + "\n"
    print(block)
    if args.out != "-":
        with open(args.out, "w") as f:
            f.write(block)
    return block


if __name__ == "__main__":
    main()
