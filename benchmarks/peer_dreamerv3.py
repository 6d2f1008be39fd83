"""hip_jax against the official DreamerV3 on the same machine, in the same hour (a peer benchmark).

    python benchmarks/peer_dreamerv3.py OUT --peer CHECKOUT --peer-python VENV/bin/python
        [--task cheetah_run] [--variants NAME,...] [--seeds 0,1] [--minutes 30]
        [--side-by-side] [--report-only]

Runs each variant (:data:`VARIANTS`) for each seed as one process for ``--minutes`` of wall time
(then SIGTERM, and SIGKILL 120 s later), one after another with both cores, or with
``--side-by-side`` a peer variant and a hip_jax variant of the same seed at once, each pinned to
one core (``taskset``). Every 5 s it notes which log records have appeared, so every record
gets a wall time from its process's start. Then ``OUT/peer.md`` (a table per variant and the
ratios ours / peer) and ``OUT/peer_anytime.png`` (training-episode return against wall time).

- **The peer** is DreamerV3 as its README runs it (``dreamerv3/main.py --configs dmc_proprio
  --task dmc_<task> --jax.platform cpu --jax.prealloc False``; ``dmc_proprio`` is ``size1m``
  with train ratio 1024: one update of 16 x 64 replayed steps per env step), from a checkout
  and a virtual environment the user builds (``benchmarks/peer_setup.sh``); nothing of it is in
  this repository. ``--jax.compute_dtype float32`` throughout: its default bfloat16 was slower on
  this CPU (0.27 against 0.45 updates/s). It logs every 30 s (``--run.log_every 30``) so that
  the curves have points; its records give ``step`` (env steps), ``fps/policy``, ``fps/train``
  (replayed steps trained per second), ``episode/score`` and the parameter count
  (``*/param_count``).
- **Its per-step rendering.** DreamerV3's DMC environment renders a 64x64 frame every step
  even for proprioceptive tasks (for its logged videos; ``embodied/envs/dmc.py``). Variant
  ``peer_norender`` replaces dm_control's ``Physics.render`` by a function that returns a black
  frame of the same shape, inside the peer's process only (``RENDERLESS`` below), so both
  figures are reported; ``peer_ratio32_norender`` does the same at train ratio 32, where a
  frame (38-84 ms) weighs more against the 1/32 update of each env step.
- **hip_jax** runs ``python -m hip_jax.run --exp <task> --agent vanilla`` (no task input; the
  single-task entry) on the smoke preset, and on a size matched to the peer's (``hip_matched``:
  GRU 512, hidden 64, every MLP 64 wide, as ``size1m``'s ``deter 512, hidden 64, units 64``).
  Its records give ``env_steps``, ``train_return`` (the episodes that ended in the epoch) and
  ``eval_return``; its updates per env step are ``train_steps / epoch_steps`` of the config.

Read the ratios with the caveats the report prints: different algorithms (Dreamer v1's world
model with its actor against DreamerV3's), sizes, train ratios and action repeats (hip_jax's DMC
entries repeat each action twice, DreamerV3 at HEAD once; both count simulator control steps).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
from _common import commit

from hip_jax.runs import children

# The peer's process without its per-step rendering: dm_control's Physics.render returns a
# black frame of the requested size (the peer asks for 64 x 64); then its main.py as a script.
RENDERLESS = (
    "import runpy, sys, numpy as np\n"
    "from dm_control.mujoco import engine\n"
    "def _black(self, height=240, width=320, *args, **kwargs):\n"
    "    return np.zeros((height, width, 3), np.uint8)\n"
    "engine.Physics.render = _black\n"
    "sys.argv = sys.argv[1:]\n"
    "runpy.run_path(sys.argv[0], run_name='__main__')\n"
)
MATCHED = ("agent.deter_size=512", "agent.hidden_size=64", "agent.units=64",
           "agent.encoder_units=64", "agent.decoder_units=64", "agent.set_encoder_units=64")
VARIANTS = {  # name: (system, extra arguments)
    "peer": ("peer", ()),
    "peer_norender": ("peer", ()),
    "peer_ratio32": ("peer", ("--run.train_ratio", "32")),
    "peer_ratio32_norender": ("peer", ("--run.train_ratio", "32")),
    "hip_smoke": ("hip", ()),
    "hip_matched": ("hip", MATCHED),
}
POLL_S = 5.0
PEER_ENVS = 16  # the peer's environments (configs.yaml, run.envs), so episodes end in rounds


def peer_command(args, variant: str, seed: int, logdir: str) -> list[str]:
    main = os.path.join(args.peer, "dreamerv3", "main.py")
    flags = ["--configs", "dmc_proprio", "--task", f"dmc_{args.task}", "--jax.platform", "cpu",
             "--jax.prealloc", "False", "--jax.compute_dtype", "float32", "--logdir", logdir,
             "--seed", str(seed), "--run.log_every", "30",
             *VARIANTS[variant][1]]
    if variant.endswith("_norender"):
        return [args.peer_python, "-c", RENDERLESS, main, *flags]
    return [args.peer_python, main, *flags]


def hip_command(args, variant: str, seed: int, out: str) -> list[str]:
    return [sys.executable, "-m", "hip_jax.run", "--exp", args.task, "--agent", "vanilla",
            "--preset", "smoke", "--seeds", "1", "--seed-offset", str(seed), "--out", out,
            "--no-progress", "train.env_steps=10000000", *VARIANTS[variant][1]]


def records_path(system: str, folder: str, seed: int) -> str:
    """The log records of one run in its folder ``OUT/<variant>/seed_<k>``: the peer's
    ``logdir/metrics.jsonl``, hip_jax's ``run/seed_<k>/metrics.jsonl``."""
    if system == "peer":
        return os.path.join(folder, "logdir", "metrics.jsonl")
    return os.path.join(folder, "run", f"seed_{seed}", "metrics.jsonl")


def read_jsonl(path: str) -> list[dict]:
    """The complete lines of a JSONL file (a line being written is left for the next poll)."""
    if not os.path.exists(path):
        return []
    out = []
    with open(path) as f:
        for line in f:
            if line.endswith("\n") and line.strip():
                try:
                    out.append(json.loads(line))
                except json.JSONDecodeError:
                    pass
    return out


def run_timed(cmd: list[str], log_path: str, rec_path: str, seconds: float,
              cpu: int | None) -> tuple[subprocess.Popen, list[float]]:
    """Start ``cmd`` (pinned to core ``cpu`` if given); returns the process and a list that
    :func:`watch` fills with the wall time of each record of ``rec_path`` as it appears."""
    if cpu is not None:
        cmd = ["taskset", "-c", str(cpu), *cmd]
    log = open(log_path, "w")
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = children.popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                            cwd=os.path.dirname(log_path))
    proc.hip_deadline = time.time() + seconds  # type: ignore[attr-defined]
    proc.hip_rec = rec_path  # type: ignore[attr-defined]
    proc.hip_start = time.time()  # type: ignore[attr-defined]
    return proc, []


def watch(jobs: list[tuple[subprocess.Popen, list[float]]]) -> None:
    """Poll the jobs until every one has ended, stopping each at its deadline (SIGTERM, then
    SIGKILL after 120 s); ``times`` gets the seconds since start of each new record."""
    termed: dict[int, float] = {}
    while any(p.poll() is None for p, _ in jobs):
        time.sleep(POLL_S)
        now = time.time()
        for proc, times in jobs:
            n = len(read_jsonl(proc.hip_rec))
            times.extend([now - proc.hip_start] * (n - len(times)))
            if proc.poll() is None and now > proc.hip_deadline:
                if proc.pid not in termed:
                    proc.send_signal(signal.SIGTERM)
                    termed[proc.pid] = now
                elif now - termed[proc.pid] > 120:
                    proc.kill()
    for proc, times in jobs:  # records written while stopping
        n = len(read_jsonl(proc.hip_rec))
        times.extend([time.time() - proc.hip_start] * (n - len(times)))


def peer_series(records: list[dict], times: list[float]) -> dict:
    """Per record of the peer: wall s, env steps, the training-episode return (the mean of its
    latest :data:`PEER_ENVS` episodes, one round of its environments, as hip_jax's
    ``train_return`` is the mean of an epoch's episodes), fps; and its parameter count (the sum
    of its optimisers' ``*/param_count``). The peer writes one record per ended episode."""
    out = dict(t=[], steps=[], score=[], policy_fps=[], train_fps=[], params=None)
    episodes: list[float] = []
    for rec, t in zip(records, times, strict=False):
        if "episode/score" in rec:
            episodes.append(float(rec["episode/score"]))
        out["t"].append(t)
        out["steps"].append(rec.get("step", np.nan))
        out["score"].append(float(np.mean(episodes[-PEER_ENVS:])) if episodes else np.nan)
        out["policy_fps"].append(rec.get("fps/policy", np.nan))
        out["train_fps"].append(rec.get("fps/train", np.nan))
        counts = [v for k, v in rec.items() if k.endswith("/param_count")]
        if counts:
            out["params"] = int(sum(counts))
    return out


def hip_series(records: list[dict], times: list[float]) -> dict:
    out = dict(t=[], steps=[], score=[], eval=[], chunk_s=[])
    score = np.nan
    for rec, t in zip(records, times, strict=False):
        if rec.get("train_return") is not None:
            score = rec["train_return"]
        out["t"].append(t)
        out["steps"].append(rec["env_steps"])
        out["score"].append(score)
        out["eval"].append(rec.get("eval_return", np.nan))
        out["chunk_s"].append(rec.get("chunk_seconds", np.nan))
    return out


def rates(series: dict) -> dict:
    """Compile time (wall s to the first record), and env steps/s between the first and the
    last record (after compilation); for the peer between its first and last record with
    training (``fps/train`` > 0) where there are two, since it collects without training until
    its replay holds one batch."""
    t, steps = np.asarray(series["t"], float), np.asarray(series["steps"], float)
    if t.size == 0:
        return dict(first_record_s=np.nan, env_steps_per_s=np.nan, env_steps=0)
    first = float(t[0])
    if "train_fps" in series:
        training = np.flatnonzero(np.nan_to_num(np.asarray(series["train_fps"], float)) > 0)
        if training.size >= 2:
            t, steps = t[training], steps[training]
        return dict(first_record_s=first, env_steps=int(np.nanmax(steps)),
                    env_steps_per_s=_slope(t, steps))
    return dict(first_record_s=first, env_steps=int(steps[-1]), env_steps_per_s=_slope(t, steps))


def _slope(t: np.ndarray, steps: np.ndarray) -> float:
    return float((steps[-1] - steps[0]) / (t[-1] - t[0])) if t.size > 1 and t[-1] > t[0] \
        else float("nan")


def hip_facts(task: str, extra: tuple[str, ...]) -> dict:
    """hip_jax's parameter count (world model, actor, critic; shapes only, nothing compiled) and
    updates per env step of the smoke preset with ``extra`` overrides."""
    import jax

    from hip_jax import experiments
    from hip_jax.training.trainer import Trainer

    config = experiments.build(task, "vanilla", "smoke", list(extra))
    trainer = Trainer(config)
    state = jax.eval_shape(trainer.agent.init, jax.random.key(0))
    params = sum(int(np.prod(x.shape)) for tree in (state.wm_params, state.actor_params,
                 state.critic_params) for x in jax.tree_util.tree_leaves(tree))
    t = config.train
    epoch = t.epoch_steps or t.episode_env_steps(trainer.env.episode_length)
    a = config.agent
    return dict(params=params, updates_per_env_step=t.train_steps / epoch,
                replayed_per_update=a.batch_size * a.seq_len)


def summarise(args, runs: dict) -> list[dict]:
    rows = []
    for (variant, seed), run in sorted(runs.items()):
        system = VARIANTS[variant][0]
        r = rates(run["series"])
        row = dict(variant=variant, seed=seed, **r, params=run.get("params"))
        if system == "peer":
            fps = np.asarray(run["series"]["train_fps"], float)
            fps = fps[np.isfinite(fps) & (fps > 0)]
            row["updates_per_s"] = float(fps[-1] / (16 * 64)) if fps.size else 0.0
        else:
            row["updates_per_s"] = r["env_steps_per_s"] * run["updates_per_env_step"]
        score = np.asarray(run["series"]["score"], float)
        row["last_score"] = float(score[np.isfinite(score)][-1]) if np.isfinite(score).any() \
            else np.nan
        rows.append(row)
    return rows


def report(args, runs: dict) -> str:
    rows = summarise(args, runs)
    by = {}
    for row in rows:
        by.setdefault(row["variant"], []).append(row)

    def mean(variant, key):
        v = [r[key] for r in by.get(variant, []) if r[key] is not None and np.isfinite(r[key])]
        return float(np.mean(v)) if v else np.nan

    how = "side by side, one core each" if args.side_by_side else "one after another, both cores"
    run_commits = ", ".join(sorted({str(run.get("commit", "unrecorded")) for run in runs.values()}))
    lines = [f"# hip_jax against DreamerV3 on `{args.task}` ({args.minutes:g} min per run, {how})",
             "", f"Runs at commit {run_commits}; report at {commit()}; peer checkout "
             f"{args.peer or '(not given)'}; seeds {args.seeds}.", "",
             "| variant | seed | compile (s to first record) | env steps | env steps/s | "
             "updates/s | parameters | last training-episode return |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        params = "-" if r["params"] is None else f"{r['params']:,}"
        lines.append(f"| {r['variant']} | {r['seed']} | {r['first_record_s']:.0f} | "
                     f"{r['env_steps']:,} | {r['env_steps_per_s']:.2f} | "
                     f"{r['updates_per_s']:.2f} | {params} | {r['last_score']:.1f} |")
    lines += ["", "Ratios ours / peer (means over seeds):", "",
              "| ours | peer | env steps/s | updates/s | return at the end |",
              "|---|---|---|---|---|"]
    for ours in [v for v in by if VARIANTS[v][0] == "hip"]:
        for peer in [v for v in by if VARIANTS[v][0] == "peer"]:
            q = [mean(ours, k) / mean(peer, k) if mean(peer, k) else np.nan
                 for k in ("env_steps_per_s", "updates_per_s")]
            lines.append(f"| {ours} | {peer} | {q[0]:.1f}x | {q[1]:.1f}x | "
                         f"{mean(ours, 'last_score'):.1f} vs {mean(peer, 'last_score'):.1f} |")
    lines += ["", "Caveats: different algorithms (Dreamer v1's world model and actor against "
              "DreamerV3's), sizes, train ratios (peer: 1 update of 16 x 64 steps per env step at "
              "1024, 1/32 of that at 32; hip_jax smoke: 0.05 updates of 16 x 32), action repeats "
              "(hip_jax 2, DreamerV3 at HEAD 1; both count simulator control steps). The peer's "
              "updates/s is its last `fps/train` / 1,024; hip_jax's is env steps/s x updates per "
              "env step. Compile is the wall time to each process's first log record (the peer's "
              "first record waits for its first 30-s log interval too)."]
    return "\n".join(lines) + "\n"


def plot(args, runs: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    colors = {}
    for (variant, _seed), run in sorted(runs.items()):
        s = run["series"]
        first = variant not in colors
        color = colors.setdefault(variant, f"C{len(colors)}")
        t = np.asarray(s["t"], float) / 60.0
        y = np.asarray(s["score"], float)
        ax.plot(t, y, color=color, marker=".", label=variant if first else None)
    ax.set_xlabel("wall time (min, compilation included)")
    ax.set_ylabel("training-episode return")
    ax.set_title(f"{args.task}: return against wall time on this machine")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def collect(args) -> dict:
    """Read every run folder of ``OUT`` back (records and their wall times)."""
    runs = {}
    for variant in args.variants:
        system = VARIANTS[variant][0]
        for seed in args.seeds:
            folder = os.path.join(args.out, variant, f"seed_{seed}")
            rec_path = records_path(system, folder, seed)
            times_path = os.path.join(folder, "record_times.json")
            if not os.path.exists(times_path):
                continue
            with open(times_path) as f:
                meta = json.load(f)
            records = read_jsonl(rec_path)
            series = (peer_series if system == "peer" else hip_series)(records, meta["times"])
            runs[(variant, seed)] = dict(series=series, **{k: v for k, v in meta.items()
                                                            if k != "times"})
            if system == "peer":
                runs[(variant, seed)]["params"] = series["params"]
    return runs


def launch(args, variant: str, seed: int, cpu: int | None):
    system, _ = VARIANTS[variant]
    folder = os.path.join(args.out, variant, f"seed_{seed}")
    os.makedirs(folder, exist_ok=True)
    if system == "peer":
        cmd = peer_command(args, variant, seed, os.path.join(folder, "logdir"))
        meta = {}
    else:
        cmd = hip_command(args, variant, seed, os.path.join(folder, "run"))
        meta = hip_facts(args.task, VARIANTS[variant][1])
    rec = records_path(system, folder, seed)
    proc, times = run_timed(cmd, os.path.join(folder, "output.log"), rec, args.minutes * 60, cpu)
    return proc, times, folder, dict(meta, command=cmd, commit=commit())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out")
    p.add_argument("--peer", help="a checkout of danijar/dreamerv3")
    p.add_argument("--peer-python", help="the peer's interpreter (benchmarks/peer_setup.sh)")
    p.add_argument("--task", default="cheetah_run", choices=("cheetah_run", "walker_walk",
                                                             "pendulum_swingup"))
    p.add_argument("--variants", default="peer,hip_smoke")
    p.add_argument("--seeds", default="0,1")
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--side-by-side", action="store_true")
    p.add_argument("--report-only", action="store_true")
    args = p.parse_args(argv)
    args.variants = [v for v in args.variants.split(",") if v]
    bad = [v for v in args.variants if v not in VARIANTS]
    if bad:
        p.error(f"--variants: unknown {bad}; allowed: {tuple(VARIANTS)}")
    try:
        args.seeds = [int(s) for s in args.seeds.split(",") if s]
    except ValueError:
        p.error(f"--seeds: {args.seeds!r} is not a comma-separated list of integers")
    if args.minutes <= 0:
        p.error("--minutes must be > 0")
    peers = [v for v in args.variants if VARIANTS[v][0] == "peer"]
    if not args.report_only and peers:
        if not (args.peer and os.path.isfile(os.path.join(args.peer, "dreamerv3", "main.py"))):
            p.error("--peer must be a checkout of danijar/dreamerv3 (dreamerv3/main.py)")
        if not (args.peer_python and os.access(args.peer_python, os.X_OK)):
            p.error("--peer-python must be the peer's interpreter (benchmarks/peer_setup.sh)")
    args.peer = os.path.abspath(args.peer) if args.peer else ""
    args.out = os.path.abspath(args.out)
    os.makedirs(args.out, exist_ok=True)
    if not args.report_only:
        ours = [v for v in args.variants if VARIANTS[v][0] == "hip"]
        if args.side_by_side:  # pairs of one peer and one hip_jax variant, one core each
            if len(peers) != len(ours):
                p.error("--side-by-side needs as many peer variants as hip_jax variants")
            groups = [[(a, s, 0), (b, s, 1)] for a, b in zip(peers, ours, strict=True)
                      for s in args.seeds]
        else:
            groups = [[(v, s, None)] for v in args.variants for s in args.seeds]
        for group in groups:
            started = [launch(args, v, s, cpu) for v, s, cpu in group]
            print(f"{time.strftime('%H:%M:%S')} running {[(v, s) for v, s, _ in group]} for "
                  f"{args.minutes:g} min", flush=True)
            watch([(proc, times) for proc, times, _, _ in started])
            for (proc, times, folder, meta) in started:
                with open(os.path.join(folder, "record_times.json"), "w") as f:
                    json.dump(dict(meta, times=times, returncode=proc.returncode), f)
    runs = collect(args)
    if not runs:
        print("no finished runs in", args.out, file=sys.stderr)
        return 2
    text = report(args, runs)
    with open(os.path.join(args.out, "peer.md"), "w") as f:
        f.write(text)
    plot(args, runs, os.path.join(args.out, "peer_anytime.png"))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
