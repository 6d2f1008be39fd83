"""The model-free reference (results/model-free/): Brax's SAC on hip_jax environments through
``hip_jax.interfaces.brax_env``, with the task in the observation or not.

    python studies/model_free.py OUT [--runs RUN,RUN,...] [--seeds 3] [--env-steps 50000]
        [--episode-length 500] [--evals 21] [--num-envs 8] [--updates-per-step 8]
        [--batch-size 256] [--min-replay 5000] [--eval-envs 16] [--plot-only]

A RUN is an environment or experiment name (``hip_jax.interfaces.named``), with ``:task`` to append
the oracle task vector to the observation (the model-free Oracle); the default runs are
``halfcheetah`` (forwards), ``halfcheetah_target_velocity_pair_inter`` (target 0 or 2 m/s per
episode) and the same with ``:task``. Seeds run one after another in this process (Brax's SAC
is not vmappable over seeds); JAX's persistent compilation cache makes every seed after the
first skip compilation.

Why SAC, not PPO: the comparison is at the model-based study's budget (4-5 x 10^4 environment
steps per seed, ``results/``), and what this machine affords: SAC at one update per step ran
about 70 env steps/s on the 2 shared CPU cores (2026-12-16, 8 environments, batch 256), so
30 minutes are about 10^5 steps. SAC's replay reuses every transition; PPO's on-policy updates
need orders of magnitude more steps on HalfCheetah (Brax's own PPO settings train for tens of
millions), so at this budget it would show only that it has not started.

SAC settings (flags; the defaults are SAC's paper values where Brax's differ): 8 environments,
8 updates of a batch of 256 per actor step (1 update per environment step), learning rate
3e-4, discount 0.99, tau 0.005, automatic entropy, observation normalisation, (256, 256)
networks (Brax's), 5,000 steps of prefill with the initial policy, a replay buffer of the
whole run, deterministic evaluation. Episodes are ``--episode-length`` steps (500: the smoke
preset's, so returns compare with the model-based study in ``results/``); no action repeat.

Evaluation: Brax's ``Evaluator`` (``--eval-envs`` episodes, new random tasks each time), at
``--evals`` points (the first before training). For an environment whose tasks have levels
(``target_velocity`` with ``levels``, a DMC multi-task benchmark) the evaluation environment
also reports the return and mean x-velocity per level (``returns_by_task``). The standing-still
reference (zero actions) is measured once per run on the native environment's fixed
evaluation set (``Env.reset_evaluation``), overall and per level.

Writes ``OUT/<run>/seed<k>.jsonl`` (one line per evaluation: ``env_steps``, ``eval_return``,
``returns_by_task``, ``velocity_by_task``, ``train_sps`` (Brax's ``training/sps``: environment
steps per second of the last training epoch, the first one including compilation), ``wall_s``
and SAC's losses), ``OUT/<run>/meta.json`` (settings, standing-still returns, commit),
``OUT/progress.csv`` (every evaluation of every run) and ``OUT/curves.png``. ``--plot-only``
rewrites the last two from the JSONL files.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _common import commit  # noqa: E402  (the benchmarks' helper: the commit of a record)

import hip_jax  # noqa: E402
from hip_jax import interfaces
from hip_jax.envs.dmc import DMCEnv
from hip_jax.interfaces import named
from hip_jax.interfaces.brax_interface import brax_training_compat

DEFAULT_RUNS = ("halfcheetah,halfcheetah_target_velocity_pair_inter,"
                "halfcheetah_target_velocity_pair_inter:task")


def parse_runs(text: str) -> list[tuple[str, bool]]:
    """``"a,b:task"`` -> ``[("a", False), ("b", True)]``; names are checked when built."""
    runs = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, _, flag = part.partition(":")
        if flag not in ("", "task"):
            raise ValueError(f"--runs: {part!r}: expected NAME or NAME:task")
        runs.append((name, flag == "task"))
    if not runs:
        raise ValueError("--runs: expected at least one run")
    return runs


def run_label(name: str, task_in_obs: bool) -> str:
    return name + ("+task" if task_in_obs else "")


def task_levels(native) -> list[tuple[str, np.ndarray]]:
    """``(label, task vector)`` of every task level of ``native``, or [] where tasks vary
    continuously (or there is no task)."""
    if native.task_size == 0:
        return []
    if isinstance(native, DMCEnv):
        return [(t, np.eye(native.task_size, dtype=np.float32)[i])
                for i, t in enumerate(native.tasks)]
    config = getattr(native, "config", None)
    if config is None or config.families != ("target_velocity",) or config.levels < 2:
        return []
    values = np.linspace(*config.range("target_velocity"), config.levels, dtype=np.float32)
    return [(native.task_label(np.array([v])), np.array([v])) for v in values]


def task_metrics_env(env, levels):
    """A Brax wrapper of ``env`` (a ``BraxEnv``) whose ``metrics`` add, per level L, the reward
    ``return|L``, x-velocity ``velocity|L`` and episode count ``episodes|L`` of the episodes of
    that level (Brax's evaluator sums metrics per episode and averages them over episodes)."""
    from brax.envs.base import Wrapper

    vectors = jnp.asarray(np.stack([v for _, v in levels])) if levels else None

    def extra(native_state, reward, velocity):
        match = jnp.all(jnp.isclose(native_state.info["task"][None], vectors, atol=1e-4), -1)
        first = (native_state.step == 0).astype(jnp.float32)
        out = {}
        for i, (label, _) in enumerate(levels):
            m = match[i].astype(jnp.float32)
            out.update({f"return|{label}": reward * m, f"velocity|{label}": velocity * m,
                        f"episodes|{label}": first * m})
        return out

    class TaskLevelMetrics(Wrapper):
        def reset(self, rng):
            state = self.env.reset(rng)
            zero = jnp.zeros_like(state.reward)
            added = extra(state.pipeline_state, zero, zero) if levels else {}
            return state.replace(metrics={**state.metrics, **jax.tree.map(jnp.zeros_like,
                                                                           added)})

        def step(self, state, action):
            nxt = self.env.step(state, action)
            if not levels:
                return nxt
            velocity = nxt.metrics.get("x_velocity", jnp.zeros_like(nxt.reward))
            added = extra(state.pipeline_state, nxt.reward, velocity)  # the task of the step
            return nxt.replace(metrics={**nxt.metrics, **added})

    return TaskLevelMetrics(env)


def standing_still(native, count: int = 8) -> dict:
    """Mean return of zero actions on the fixed evaluation set of ``count`` episodes (its
    targets spread over their range, every DMC task): overall and per task label."""
    def episode(keys):
        idx = jnp.arange(count)
        state = jax.vmap(lambda k, i: native.reset_evaluation(k, i, count))(keys, idx)
        zeros = jnp.zeros((count, native.action_size))

        def body(carry, _):
            st, total, alive = carry
            st = jax.vmap(native.step)(st, zeros)
            total = total + alive * st.reward
            return (st, total, alive * (1.0 - st.done)), None

        start = (state, jnp.zeros(count), jnp.ones(count))
        (_, total, _), _ = jax.lax.scan(body, start, None, length=native.episode_length)
        return total, state.info["task"]

    total, tasks = jax.device_get(jax.jit(episode)(jax.random.split(jax.random.PRNGKey(0),
                                                                   count)))
    out = {"all": float(np.mean(total))}
    for ret, task in zip(total, tasks, strict=True):
        label = native.task_label(task)
        if label is not None:
            out.setdefault(label, []).append(float(ret))
    return {k: (float(np.mean(v)) if isinstance(v, list) else v) for k, v in out.items()}


def record(step: int, metrics: dict, levels, episode_length: int, start: float) -> dict:
    """One JSONL line from the metrics Brax's SAC passes to its ``progress_fn``."""
    rec = {"env_steps": int(step), "eval_return": float(metrics["eval/episode_reward"]),
           "eval_return_std": float(metrics["eval/episode_reward_std"]),
           "wall_s": round(time.time() - start, 2),
           "eval_s": round(float(metrics.get("eval/epoch_eval_time", float("nan"))), 2)}
    by_task, velocity = {}, {}
    for label, _ in levels:
        n = float(metrics[f"eval/episode_episodes|{label}"])
        ok = n > 0
        by_task[label] = float(metrics[f"eval/episode_return|{label}"]) / n if ok else None
        velocity[label] = (float(metrics[f"eval/episode_velocity|{label}"])
                           / (n * episode_length) if ok else None)
    if levels:
        rec.update(returns_by_task=by_task, velocity_by_task=velocity)
    for key in ("sps", "critic_loss", "actor_loss", "alpha"):
        if f"training/{key}" in metrics:
            rec[f"train_{key}"] = float(metrics[f"training/{key}"])
    return rec


def train_run(name: str, task_in_obs: bool, seed: int, args, folder: Path) -> None:
    """One SAC run; its evaluations go to ``folder/seed<seed>.jsonl`` as they come."""
    from brax.training.agents.sac import train as sac

    env = interfaces.brax_env(name, task_in_obs=task_in_obs, episode_length=args.episode_length)
    levels = task_levels(env.native)
    path = folder / f"seed{seed}.jsonl"
    path.write_text("")
    start = time.time()

    def progress(step, metrics):
        rec = record(step, metrics, levels, env.episode_length, start)
        with open(path, "a") as f:
            f.write(json.dumps(rec) + "\n")
        extra = "" if not levels else "  " + "  ".join(
            f"{k} {v:.0f}" for k, v in rec["returns_by_task"].items() if v is not None)
        print(f"[{folder.name} seed {seed}] {step:>8d} env steps  eval {rec['eval_return']:8.1f}"
              f"{extra}  ({rec['wall_s']:.0f} s)", flush=True)

    with brax_training_compat():  # brax 0.14.2 on JAX 0.10 (hip_jax.interfaces.brax_interface)
        sac.train(environment=env, eval_env=task_metrics_env(env, levels),
                  num_timesteps=args.env_steps, episode_length=env.episode_length,
                  action_repeat=1, num_envs=args.num_envs, num_eval_envs=args.eval_envs,
                  learning_rate=args.lr, discounting=args.discount, seed=seed,
                  batch_size=args.batch_size, num_evals=args.evals, normalize_observations=True,
                  reward_scaling=args.reward_scaling, tau=args.tau,
                  min_replay_size=args.min_replay, grad_updates_per_step=args.updates_per_step,
                  deterministic_eval=True, progress_fn=progress)


def read_runs(out: Path) -> dict[str, dict]:
    """``{run: {"meta": ..., "seeds": {seed: [records]}}}`` of every run folder in ``out``."""
    runs = {}
    for meta_path in sorted(out.glob("*/meta.json")):
        folder = meta_path.parent
        seeds = {}
        for path in sorted(folder.glob("seed*.jsonl")):
            lines = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
            seeds[int(path.stem[4:])] = lines
        runs[folder.name] = {"meta": json.loads(meta_path.read_text()), "seeds": seeds}
    return runs


def write_table(out: Path, runs: dict) -> None:
    """``out/progress.csv``: one row per evaluation of every seed of every run."""
    labels = sorted({k for r in runs.values() for lines in r["seeds"].values()
                     for rec in lines for k in rec.get("returns_by_task", {})})
    with open(out / "progress.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run", "seed", "env_steps", "eval_return", *[f"return {k}" for k in labels],
                    "standing_still", "wall_s"])
        for run, r in runs.items():
            still = r["meta"]["standing_still"]["all"]
            for seed, lines in r["seeds"].items():
                for rec in lines:
                    by = rec.get("returns_by_task", {})
                    w.writerow([run, seed, rec["env_steps"], rec["eval_return"],
                                *["" if by.get(k) is None else by[k] for k in labels],
                                still, rec["wall_s"]])


def plot(out: Path, runs: dict) -> None:
    """``out/curves.png``: a panel per run, every seed thin, the mean over seeds thick, the
    per-level means dashed and the standing-still returns dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, max(1, len(runs)), figsize=(5 * max(1, len(runs)), 3.8),
                             squeeze=False)
    for ax, (run, r) in zip(axes[0], runs.items(), strict=False):
        curves = [lines for lines in r["seeds"].values() if lines]
        for lines in curves:
            ax.plot([x["env_steps"] for x in lines], [x["eval_return"] for x in lines],
                    color="C0", alpha=0.3, lw=0.8)
        n = min((len(c) for c in curves), default=0)
        if n:
            steps = [x["env_steps"] for x in curves[0][:n]]
            mean = np.mean([[x["eval_return"] for x in c[:n]] for c in curves], 0)
            ax.plot(steps, mean, color="C0", lw=2, marker=".",
                    label=f"SAC, mean of {len(curves)} seed(s)")
            labels = list(curves[0][0].get("returns_by_task", {}))
            for i, label in enumerate(labels):
                vals = [[np.nan if x["returns_by_task"][label] is None
                         else x["returns_by_task"][label] for x in c[:n]] for c in curves]
                vals = np.array(vals, float)
                count = np.sum(np.isfinite(vals), 0)
                mean = np.where(count > 0, np.nansum(vals, 0) / np.maximum(count, 1), np.nan)
                ax.plot(steps, mean, color=f"C{i + 1}", ls="--", marker=".", label=label)
        still = r["meta"]["standing_still"]
        for i, (label, value) in enumerate(still.items()):
            color = "k" if label == "all" else f"C{i}"
            ax.axhline(value, color=color, ls=":", lw=1, label=f"standing still ({label})")
        ax.set_title(run, fontsize=9)
        ax.set_xlabel("env steps")
        ax.set_ylabel(f"return per {r['meta']['episode_length']}-step episode")
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=120)
    plt.close(fig)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", type=Path)
    p.add_argument("--runs", default=DEFAULT_RUNS, help="NAME[:task],... (module docstring)")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--seed-offset", type=int, default=0)
    p.add_argument("--env-steps", type=int, default=50_000, help="per run, prefill included")
    p.add_argument("--episode-length", type=int, default=500)
    p.add_argument("--evals", type=int, default=21, help="evaluations, the first before training")
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--updates-per-step", type=int, default=8, help="SGD steps per actor step")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--min-replay", type=int, default=5000, help="prefill steps")
    p.add_argument("--eval-envs", type=int, default=16)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--discount", type=float, default=0.99)
    p.add_argument("--tau", type=float, default=0.005)
    p.add_argument("--reward-scaling", type=float, default=1.0)
    p.add_argument("--plot-only", action="store_true", help="rewrite progress.csv, curves.png")
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.plot_only:
        try:
            runs = parse_runs(args.runs)
            for name, _ in runs:  # every name and setting checked before anything compiles
                named.config(name, episode_length=args.episode_length)
        except ValueError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        hip_jax.enable_compilation_cache()
        for name, task_in_obs in runs:
            folder = args.out / run_label(name, task_in_obs)
            folder.mkdir(exist_ok=True)
            native = named.make(name, episode_length=args.episode_length)
            meta = {"run": folder.name, "name": name, "task_in_obs": task_in_obs,
                    "episode_length": native.episode_length,
                    "standing_still": standing_still(native),
                    "settings": {k: (str(v) if isinstance(v, Path) else v)
                                 for k, v in vars(args).items()},
                    "commit": commit(), "device": str(jax.devices()[0])}
            (folder / "meta.json").write_text(json.dumps(meta, indent=1))
            for seed in range(args.seed_offset, args.seed_offset + args.seeds):
                train_run(name, task_in_obs, seed, args, folder)
                runs_so_far = read_runs(args.out)
                write_table(args.out, runs_so_far)
                plot(args.out, runs_so_far)
    runs_read = read_runs(args.out)
    write_table(args.out, runs_read)
    plot(args.out, runs_read)
    print(f"wrote {args.out / 'progress.csv'} and {args.out / 'curves.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
