"""Single-task DMC against DreamerV3's published learning curves (the held-out reference).

    python studies/dmc_single_task.py OUT --dreamerv3-scores PATH [--tasks T,T,...]
        [--variants NAME,NAME,...] [--seeds 3] [--env-steps 100000] [--preset smoke]
        [--at 50000,100000] [--parallel 1] [--report-only] [--cpu-costs DIR]

Vanilla Dreamer (no task input) of hip_jax on DMC single tasks, one run folder per task and
variant (``OUT/<task>/<variant>``, seeds vmapped in one ``python -m hip_jax.run`` process each,
one after another, or ``--parallel N`` at once on a GPU, each logging to
``OUT/<task>/<variant>.log``; a SIGTERM to the script reaches the runs, which checkpoint and
stop; a folder that exists is continued with ``--extend``, so an interrupted benchmark resumes),
then a report beside DreamerV3's own curves:

- ``OUT/dmc_single_task.md``: per task and variant the IQM over seeds of the evaluation return
  at each ``--at`` step (the last evaluation at or before it; ``-`` until every seed is there),
  DreamerV3's mean over its seeds at the same env steps, the fraction of it reached, and the wall
  time of the run (the sum of its chunks' ``chunk_seconds``, compilation included);
- ``OUT/dmc_single_task.png``: return against env steps, one panel per task, the IQM and 95%
  stratified-bootstrap band of each variant, DreamerV3's mean and the range of its seeds.

The reference is DreamerV3's published file ``scores/dmc_proprio-dreamerv3.json.gz`` of the
repository danijar/dreamerv3 (a list of ``{"task", "method", "seed", "xs", "ys"}``, 5 seeds a
task, an evaluation every 10k env steps), read at run time from the path given: nothing of it is
copied here. Its ``xs`` are env steps at DreamerV3's HEAD DMC setting ``repeat: 1``
(``dreamerv3/configs.yaml`` ``env.dmc``); hip_jax's registry entries use action repeat 2 and
count env steps (frames) as Dreamer v1 does, so both axes count simulator control steps and
compare at equal env steps (the policy of hip_jax acts half as often).

Variants (``--variants``, names of :data:`VARIANTS`): ``v1_v3tanh`` is today's agent (Dreamer v1's
world model with the adopted behaviour ``dreamerv3_tanh``), ``v3`` DreamerV3's world model and
critic with its actor as the bundles were until 2026-12-24 (``agent.model=dreamerv3
agent.behavior=dreamerv3`` with :data:`PRE_SWITCH` and Dreamer v1's acting noise), ``v3_tanh``
the same model with the adopted behaviour, ``v3_faithful`` the bundles as they are now
(DreamerV3's imagination loss and acting); sizes and train ratio are the preset's. The
``v3_r*`` variants (issue 30 item 3) change the train ratio, the batch length or the model size
of ``v3``; ``--cpu-costs DIR`` (``DIR/<task>.json`` from ``benchmarks/train_throughput.py
--json``, measured on the CPU) adds ``OUT/cpu_time.md``: each run's projected CPU time
(:func:`cpu_seconds`) and its return at the CPU time ``v3`` needs for 100k env steps, with
the choice rule of ``results/dmc-single-task/train-ratio/README.md`` (:func:`choose`).
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from hip_jax.report import analysis, plots
from hip_jax.runs import children

# registry entry -> DreamerV3's task name in its scores file
TASKS = {"pendulum_swingup": "dmc_pendulum_swingup", "cup_catch": "dmc_ball_in_cup_catch",
         "walker_walk": "dmc_walker_walk", "cheetah_run": "dmc_cheetah_run"}
# the dreamerv3 bundles as they were until 2026-12-24 (item 2's runs, the train-ratio study's
# design): DreamerV2's target critic in the returns, the reward of reaching a state in its
# return, Dreamer v1's acting noise; the bundles as they are now (DreamerV3's, after
# results/dmc-single-task/imag-returns/) are the variant ``v3_faithful``
PRE_SWITCH = ("agent.imag_critic=target", "agent.imag_returns=arrival")
V3 = ("agent.model=dreamerv3", "agent.behavior=dreamerv3", *PRE_SWITCH, "agent.expl_noise=0.3")
VARIANTS = {
    "v1_v3tanh": ("agent.behavior=dreamerv3_tanh",),
    "v3": V3,
    "v3_tanh": ("agent.model=dreamerv3", "agent.behavior=dreamerv3_tanh", *PRE_SWITCH),
    # issue 30 item 3 (results/dmc-single-task/train-ratio/): the v3 recipe at 4 and 16 times
    # the smoke preset's updates per epoch (25), DreamerV3's batch length, its size1m model
    "v3_r4": (*V3, "train.train_steps=100"),
    "v3_r16": (*V3, "train.train_steps=400"),
    "v3_r4_len64": (*V3, "train.train_steps=100", "agent.seq_len=64"),
    "v3_r4_size1m": (*V3, "train.train_steps=100", "agent.deter_size=512",
                     "agent.hidden_size=64", "agent.units=64", "agent.stoch_size=32",
                     "agent.latent_classes=4"),
    # results/dmc-single-task/imag-returns/: v3 with DreamerV3's imagination loss and acting
    # (configs.yaml imag_loss slowtar False; agent.py lambda_return rew[:, 1:]; the policy's
    # sample acts, no added noise): the bundles as they are now
    "v3_faithful": ("agent.model=dreamerv3", "agent.behavior=dreamerv3"),
}


def load_reference(path: str, task: str) -> tuple[np.ndarray, np.ndarray]:
    """``(xs [P], ys [seeds, P])`` of DreamerV3's runs of ``task`` in the scores file ``path``
    (a ``.json.gz`` or plain ``.json`` list of ``{"task", "seed", "xs", "ys"}``)."""
    opener = gzip.open if path.endswith(".gz") else open
    with opener(path, "rt") as f:
        runs = [r for r in json.load(f) if r.get("task") == task]
    if not runs:
        raise ValueError(f"--dreamerv3-scores {path}: no runs of task {task!r}")
    xs = np.asarray(runs[0]["xs"], np.float64)
    ys = []
    for r in runs:  # every seed on the first seed's steps
        ys.append(np.interp(xs, np.asarray(r["xs"], np.float64), np.asarray(r["ys"], np.float64),
                            left=np.nan, right=np.nan))
    return xs, np.asarray(ys)


def reference_at(xs: np.ndarray, ys: np.ndarray, step: float) -> float:
    """DreamerV3's mean over seeds at ``step`` env steps, linear between its evaluations
    (``NaN`` outside them)."""
    return float(np.interp(step, xs, np.nanmean(ys, 0), left=np.nan, right=np.nan))


def score_at(run: plots.AgentRuns, step: float) -> tuple[float, int]:
    """``(IQM over seeds of the last evaluation at or before step, seeds that reached step)``;
    the IQM is ``NaN`` unless every seed has an evaluation at or after ``step``."""
    steps, scores, _ = plots.eval_matrix(run)
    reached = [np.any(~np.isnan(row) & (steps >= step)) for row in scores]
    finals = []
    for row in scores:
        ok = ~np.isnan(row) & (steps <= step)
        finals.append(row[ok][-1] if np.any(ok) else np.nan)
    finals = np.asarray(finals)
    if not all(reached) or np.any(np.isnan(finals)):
        return float("nan"), int(sum(reached))
    return analysis.iqm(finals), len(finals)


def wall_seconds(run: plots.AgentRuns) -> float:
    """Wall time of the run: the chunks' ``chunk_seconds`` of its first seed (the seeds share
    one process, so every seed logs the same)."""
    records = next(iter(run.records.values()))
    return float(sum(r.get("chunk_seconds") or 0.0 for r in records))


# variant -> the label of its programs in ``benchmarks/train_throughput.py``'s JSON (the train
# ratio changes how many updates an epoch runs, not what one costs)
COST_PROGRAMS = {"v1_v3tanh": "v1_v3tanh", "v3": "v3", "v3_tanh": "v3_tanh", "v3_r4": "v3",
                 "v3_r16": "v3", "v3_r4_len64": "v3_len64", "v3_r4_size1m": "v3_size1m",
                 "v3_faithful": "v3"}


def load_costs(path: str) -> dict[str, dict]:
    """``{label: row}`` of a ``benchmarks/train_throughput.py --json`` file (``update_ms``,
    ``collect_ms_per_step``, ``evaluate_s`` of each variant, measured on the CPU)."""
    with open(path) as f:
        return {r["variant"]: r for r in json.load(f)["rows"]}


def cpu_seconds(run: plots.AgentRuns, cost: dict) -> tuple[np.ndarray, np.ndarray]:
    """``(env_steps [P], projected CPU seconds [P])`` at each evaluation of ``run``: every
    epoch costs its ``train_steps * num_envs`` updates (``Trainer.epoch``) and its collected
    agent steps (``(env_steps - before) / (num_envs * action_repeat)``, the random prefill
    counted as collection), every evaluation one ``evaluate_s``; compilation and the epoch's
    one batch of behaviour diagnostics are not counted. From the first seed's records (the
    seeds share one process) and the run's ``config.json``."""
    with open(os.path.join(run.directory, "config.json")) as f:
        config = json.load(f)["config"]
    train, r = config["train"], config["env"]["action_repeat"]
    per_step = train["num_envs"] * r
    records = next(iter(run.records.values()))
    seconds, before, steps, at = 0.0, 0.0, [], []
    for rec in records:
        agent_steps = (rec["env_steps"] - before) / per_step
        seconds += (train["train_steps"] * train["num_envs"] * cost["update_ms"]
                    + agent_steps * cost["collect_ms_per_step"]) / 1e3
        before = rec["env_steps"]
        if rec.get("eval_return") is not None:
            seconds += cost["evaluate_s"]
            steps.append(rec["env_steps"])
            at.append(seconds)
    return np.asarray(steps, np.float64), np.asarray(at)


def cpu_time_report(out: str, tasks, variants, costs: str, scores_path: str,
                    base: str = "v3", step: int = 100_000) -> str:
    """Issue 30 item 3's table: per task and variant the projected CPU time to ``step`` env
    steps, the IQM over seeds at ``step`` (a) and at the CPU time ``base`` needs for ``step``
    (b: the last evaluation whose projected time is within it), each as a fraction of
    DreamerV3's published mean at ``step``; then the choice rule of
    ``results/dmc-single-task/train-ratio/README.md``: the highest mean over the tasks of b's
    fraction, the cheaper of two within 10%. ``costs``: a folder of ``<task>.json`` files of
    ``benchmarks/train_throughput.py``. Written to ``OUT/cpu_time.md``."""
    lines = ["| task | variant | CPU min to 100k | IQM at 100k | fraction | IQM at equal CPU time "
             "| at env steps | fraction |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    fractions: dict[str, list[float]] = {v: [] for v in variants}
    minutes: dict[str, list[float]] = {v: [] for v in variants}
    for task in tasks:
        table = load_costs(os.path.join(costs, f"{task}.json"))
        xs, ys = load_reference(scores_path, TASKS[task])
        ref = reference_at(xs, ys, step)
        runs = {}
        for v in [base, *variants]:
            folder = os.path.join(out, task, v)
            found = plots.find_runs(folder) if os.path.isdir(folder) else []
            if found:
                runs[v] = found[0]
        if base not in runs:
            raise ValueError(f"{task}: no run of the base variant {base!r} in {out}")
        b_steps, b_sec = cpu_seconds(runs[base], table[COST_PROGRAMS[base]])
        budget = float(np.interp(step, b_steps, b_sec))
        for v in variants:
            if v not in runs:
                continue
            v_steps, v_sec = cpu_seconds(runs[v], table[COST_PROGRAMS[v]])
            total = float(np.interp(step, v_steps, v_sec, right=np.nan))
            a, _ = score_at(runs[v], step)
            within = v_steps[v_sec <= budget + 1e-9]
            at_budget = float(within.max()) if within.size else float("nan")
            b, _ = score_at(runs[v], at_budget) if within.size else (float("nan"), 0)
            fractions[v].append(b / ref)
            minutes[v].append(total / 60)
            lines.append(f"| {task} | {v} | {_fmt(total / 60)} | {_fmt(a)} | {_fmt(a / ref, 3)} "
                         f"| {_fmt(b)} | {_fmt(at_budget)} | {_fmt(b / ref, 3)} |")
    means = {v: float(np.mean(f)) for v, f in fractions.items()
             if len(f) == len(tasks) and np.all(np.isfinite(f))}
    choice = choose(means, {v: float(np.sum(minutes[v])) for v in means}) if means else \
        "none (no variant has every task's score)"
    text = "\n".join(lines) + "\n\n" + "".join(
        f"- {v}: mean fraction at equal CPU time {m:.3f}, CPU min to 100k "
        f"{np.sum(minutes[v]):.0f} over the tasks\n" for v, m in means.items())
    text += f"\nChoice (the rule fixed in the design): **{choice}**\n"
    with open(os.path.join(out, "cpu_time.md"), "w") as f:
        f.write(text)
    return text


def choose(means: dict[str, float], cost: dict[str, float]) -> str:
    """The variant with the highest mean fraction; of those within 10% of it (relative), the
    one of least CPU cost."""
    best = max(means.values())
    close = [v for v, m in means.items() if m >= best - 0.1 * abs(best)]
    return min(close, key=lambda v: cost[v])


def run_command(out: str, task: str, variant: str, args) -> list[str]:
    folder = os.path.join(out, task, variant)
    cmd = [sys.executable, "-m", "hip_jax.run", "--exp", task, "--agent", "vanilla",
           "--seeds", str(args.seeds), "--preset", args.preset, "--out", folder,
           "--no-progress", f"train.env_steps={args.env_steps}", *VARIANTS[variant]]
    if os.path.isfile(os.path.join(folder, "config.json")):
        cmd.append("--extend")
    return cmd


def run_all(out: str, pairs: list[tuple[str, str]], args) -> int:
    """Run every ``(task, variant)``, up to ``--parallel`` processes at once (1: one after
    another, the CPU's way, each run with every core; more on a GPU, where one run of a few
    seeds is latency-bound), each logging to ``OUT/<task>/<variant>.log``. A failed run does not
    stop the others; the first failure's exit code is returned. A SIGTERM is passed on to the
    running runs (each checkpoints its last chunk and stops) and starts no new one."""
    todo, running, failed = list(pairs), [], 0

    def stop(signum, frame):  # pass SIGTERM on: each run checkpoints its chunk and stops
        todo.clear()
        for *_, proc in running:
            proc.send_signal(signal.SIGTERM)

    signal.signal(signal.SIGTERM, stop)
    while todo or running:
        while todo and len(running) < args.parallel:
            task, variant = todo.pop(0)
            cmd = run_command(out, task, variant, args)
            print(" ".join(cmd), flush=True)
            os.makedirs(os.path.join(out, task), exist_ok=True)
            log = open(os.path.join(out, task, f"{variant}.log"), "a")
            running.append((task, variant, log, children.popen(
                cmd, stdout=log, stderr=subprocess.STDOUT)))
        time.sleep(0.2)  # poll: a freed slot is refilled at once, a signal handled at once
        for item in [r for r in running if r[3].poll() is not None]:
            running.remove(item)
            task, variant, log, proc = item
            log.close()
            if proc.returncode:
                print(f"{task} {variant}: exit {proc.returncode}", file=sys.stderr)
                failed = failed or proc.returncode
    return failed


def report(out: str, tasks, variants, at, scores_path: str) -> str:
    """Write the table and the figure of what ``out`` holds; returns the table."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = ["| task | variant | seeds | " + " | ".join(
        f"IQM at {s // 1000}k | DreamerV3 at {s // 1000}k | fraction" for s in at)
        + " | wall time |", "|---|---|---:|" + "---:|---:|---:|" * len(at) + "---:|"]
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        right = max(at)
        xs, ys = load_reference(scores_path, TASKS[task])
        ax.plot(xs, np.nanmean(ys, 0), "k--", label="DreamerV3 (published, mean)")
        ax.fill_between(xs, np.nanmin(ys, 0), np.nanmax(ys, 0), color="k", alpha=0.1)
        for variant in variants:
            folder = os.path.join(out, task, variant)
            runs = plots.find_runs(folder) if os.path.isdir(folder) else []
            if not runs:
                continue
            run = runs[0]
            steps, scores, _ = plots.eval_matrix(run)
            curve = analysis.learning_curve(scores, reps=1000)
            ax.plot(steps, curve.point, label=variant)
            ax.fill_between(steps, curve.low, curve.high, alpha=0.2)
            right = max(right, float(steps.max()))
            cells = []
            for s in at:
                ours, n = score_at(run, s)
                ref = reference_at(xs, ys, s)
                frac = ours / ref if np.isfinite(ours) and ref > 0 else float("nan")
                cells.append(f"{_fmt(ours)} | {_fmt(ref)} | {_fmt(frac, 2)}")
            lines.append(f"| {task} | {variant} | {len(run.records)} | " + " | ".join(cells)
                         + f" | {wall_seconds(run) / 60:.0f} min |")
        ax.set_title(task)
        ax.set_xlabel("env steps")
        ax.set_xlim(0, 1.05 * right)  # the reference runs on to 500k
    axes[0][0].set_ylabel("evaluation return")
    for ax in axes[0]:  # each panel names its own variants (a task may lack one)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "dmc_single_task.png"), dpi=120)
    table = "\n".join(lines) + "\n"
    with open(os.path.join(out, "dmc_single_task.md"), "w") as f:
        f.write(table)
    return table


def _fmt(x: float, digits: int = 0) -> str:
    return "-" if not np.isfinite(x) else f"{x:.{digits}f}"


def _names(text: str, allowed, flag: str) -> list[str]:
    names = [t for t in text.split(",") if t]
    bad = [t for t in names if t not in allowed]
    if bad or not names:
        print(f"{flag}={text!r} is invalid: allowed a comma-separated list of {sorted(allowed)}",
              file=sys.stderr)
        raise SystemExit(2)
    return names


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out")
    p.add_argument("--dreamerv3-scores", required=True,
                   help="DreamerV3's scores/dmc_proprio-dreamerv3.json.gz")
    p.add_argument("--tasks", default=",".join(TASKS))
    p.add_argument("--variants", default="v1_v3tanh,v3")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--env-steps", type=int, default=100_000)
    p.add_argument("--preset", default="smoke")
    p.add_argument("--at", default="50000,100000")
    p.add_argument("--parallel", type=int, default=1,
                   help="runs at once (default 1: one after another)")
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--cpu-costs", default=None, metavar="DIR",
                   help="a folder of benchmarks/train_throughput.py JSON files, <task>.json: "
                        "adds OUT/cpu_time.md (return at equal projected CPU time, item 3)")
    args = p.parse_args(argv)
    if args.parallel < 1:
        print(f"--parallel={args.parallel} is invalid: allowed an integer >= 1", file=sys.stderr)
        return 2
    tasks = _names(args.tasks, TASKS, "--tasks")
    variants = _names(args.variants, VARIANTS, "--variants")
    try:
        at = [int(s) for s in args.at.split(",")]
    except ValueError:
        print(f"--at={args.at!r} is invalid: allowed comma-separated env steps", file=sys.stderr)
        return 2
    if not os.path.isfile(args.dreamerv3_scores):
        print(f"--dreamerv3-scores={args.dreamerv3_scores!r} is invalid: allowed the path of "
              "DreamerV3's scores/dmc_proprio-dreamerv3.json.gz", file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    if not args.report_only:
        rc = run_all(args.out, [(t, v) for t in tasks for v in variants], args)
        if rc:
            return rc
    print(report(args.out, tasks, variants, at, args.dreamerv3_scores))
    if args.cpu_costs:
        print(cpu_time_report(args.out, tasks, variants, args.cpu_costs, args.dreamerv3_scores))
    return 0


if __name__ == "__main__":
    sys.exit(main())
