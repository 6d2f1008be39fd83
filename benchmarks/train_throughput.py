"""Training throughput of the jitted trainer, one program at a time, variants side by side.

    python benchmarks/train_throughput.py --exp halfcheetah_target_velocity_inter --preset paper \
        --seeds 1,10 --variants base,bf16,unroll,envs4,envs16,envs64 [--json F] [--profile DIR] \
        [--dry-run] [key=value overrides for every variant]

For every (variant, number of seeds) it compiles (all programs at once, on threads) and times
separately, each after a warm-up, median of ``--repeats``:

* ``update``: a scan of ``--updates`` training updates (world model, then behaviour) of all
  seeds vmapped, from a prefilled replay: milliseconds per update;
* ``collect``: a scan of ``--collect-steps`` agent steps of exploration in every environment of
  every seed (policy, physics with action repeat, replay writes): environment steps per second;
* ``evaluate``: one evaluation (``eval_episodes`` whole episodes per seed, in parallel);
* ``chunk``: the trainer's whole chunk with ``eval_every=1`` (one epoch of the run's train
  ratio, then one evaluation), i.e. what the run executes.

Then it prints the projection ``minutes for 10 seeds x 1M env steps at the paper's train ratio``
from the chunk time: ``1e6 / (num_envs * epoch_steps)`` epochs of ``chunk - evaluate`` seconds
plus 40 evaluations (the paper's one every 25,000 steps), for runs of that many seeds vmapped
(the 10-seed row is the target). The benchmark's epoch is shortened to ``--epoch-steps``
environment steps per environment with ``train_steps`` scaled to keep 100 updates per 1,000
environment steps, so a chunk of 64 environments stays short; the projection does not depend
on it.

Variants (``--variants``): ``base`` (the config as built), ``bf16``
(``agent.compute_dtype=bfloat16``), ``unroll`` (``agent.unroll=5``), ``envsN`` (``num_envs=N``
environments per seed), ``gymsolver`` (``env.solver_iterations=100 env.ls_iterations=50``,
Gymnasium's MuJoCo solver), or ``NAME:key=value;key=value`` for any other. ``--programs``
restricts what is timed (the ``envsN`` and ``gymsolver`` variants change no update, so they
skip it). ``--dry-run`` uses the tiny preset and short scans (a CPU check of the script).
``--profile DIR`` traces one update scan and one collection scan of the first 10-seed job (or
the first job) with ``jax.profiler`` and prints the device's top operations by time.
"""

from __future__ import annotations

import argparse
import datetime
import glob
import json
import math
import statistics
import sys
import time
from collections import defaultdict

import jax
import jax.numpy as jnp
from _common import commit, compile_all

import hip_jax
from hip_jax import experiments
from hip_jax.model.update import update_step
from hip_jax.runs.runner import seed_keys
from hip_jax.training import replay
from hip_jax.training.trainer import Trainer

BUILTIN = {
    "base": [],
    "bf16": ["agent.compute_dtype=bfloat16"],
    "unroll": ["agent.unroll=5"],
    "gymsolver": ["env.solver_iterations=100", "env.ls_iterations=50"],
}
NO_UPDATE = ("gymsolver",)  # variants that change only the environment
PROGRAMS = ("update", "collect", "evaluate", "chunk")


def variant_overrides(name: str) -> list[str]:
    if ":" in name:
        return [p for p in name.split(":", 1)[1].split(";") if p]
    if name in BUILTIN:
        return BUILTIN[name]
    if name.startswith("envs") and name[4:].isdigit():
        return [f"train.num_envs={int(name[4:])}"]
    raise ValueError(f"unknown variant {name!r}: allowed {sorted(BUILTIN)}, envsN or "
                     "NAME:key=value;key=value")


def variant_label(name: str) -> str:
    return name.split(":", 1)[0]


def build_programs(trainer: Trainer, seeds: int, updates: int, collect_steps: int,
                   which: tuple) -> dict:
    """The jitted, vmapped programs of one job, lowered (compiled later, all together)."""
    cfg = trainer.config
    a = cfg.agent
    keys = seed_keys(seeds)
    init = jax.jit(jax.vmap(trainer.init))
    state = jax.eval_shape(jax.vmap(trainer.init), keys)
    seed_key = jax.ShapeDtypeStruct(keys.shape, keys.dtype)

    def update(ts, key):
        def one(agent_state, k):
            sample_key, step_key = jax.random.split(k)
            batch = replay.sample(ts.buffer, sample_key, a.batch_size, a.seq_len,
                                  a.context_size)
            agent_state, m = update_step(trainer.agent, agent_state, batch, step_key)
            return agent_state, m["model_loss"]

        # the whole agent state is an output: with only the step and the loss, XLA removed the
        # actor's and critic's updates as dead code (they do not feed the world-model loss;
        # smoke preset on the CPU: 11 s for 100 updates of 5 seeds, against 61 s in full)
        agent_state, losses = jax.lax.scan(one, ts.agent, jax.random.split(key, updates))
        return agent_state, losses.mean()

    def collect(ts, key):  # the replay is an output too: its writes are part of the cost
        return trainer.collect(ts.agent, ts.buffer, ts.collector, key, collect_steps, "explore")

    def evaluate(ts, key):
        return trainer.evaluate(ts, key)

    active = jnp.ones((cfg.train.eval_every,), bool)
    fns = dict(update=jax.vmap(update), collect=jax.vmap(collect), evaluate=jax.vmap(evaluate),
               chunk=jax.vmap(trainer.chunk, in_axes=(0, None)))
    args = dict(update=(state, seed_key), collect=(state, seed_key), evaluate=(state, seed_key),
                chunk=(state, active))
    lowered = {"init": init.lower(keys)}
    for name in which:
        lowered[name] = jax.jit(fns[name]).lower(*args[name])
    return dict(keys=keys, active=active, lowered=lowered)


def timed(fn, args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def measure(job: dict, repeats: int, evaluate_s: float | None = None) -> dict:
    """Times the job's programs; ``evaluate_s``: the baseline's evaluation time, for the
    projection of variants that change no evaluation (more environments per seed)."""
    trainer, seeds = job["trainer"], job["seeds"]
    cfg, c = trainer.config, job["compiled"]
    t0 = time.perf_counter()
    state = jax.block_until_ready(c["init"](job["keys"]))
    row = dict(init_s=time.perf_counter() - t0)
    keys = jax.random.split(jax.random.key(7), seeds)
    r, e = cfg.env.action_repeat, cfg.train.num_envs
    if "update" in c:
        row["update_ms"] = 1e3 * timed(c["update"], (state, keys), repeats) / job["updates"]
    if "collect" in c:
        sec = timed(c["collect"], (state, keys), repeats)
        row["collect_ms_per_step"] = 1e3 * sec / job["collect_steps"]
        row["collect_env_steps_per_s"] = seeds * e * job["collect_steps"] * r / sec
    if "evaluate" in c:
        row["evaluate_s"] = timed(c["evaluate"], (state, keys), repeats)
    if "chunk" in c:
        row["chunk_s"] = timed(c["chunk"], (state, job["active"]), repeats)
        ev = row.get("evaluate_s", evaluate_s)
        if ev is not None:
            epoch_s = max(row["chunk_s"] - ev, 0.0)
            epochs = 1e6 / (e * trainer.epoch_steps * r)
            row["epoch_s"] = epoch_s
            row["projection_min"] = (epochs * epoch_s + 40 * ev) / 60
    row["compile_s"] = {k: round(v, 1) for k, v in job["compile_s"].items()}
    return row


def profile(job: dict, out_dir: str, top: int = 15) -> dict:
    """A jax.profiler trace of one update scan and one collection scan: top device ops."""
    c, seeds = job["compiled"], job["seeds"]
    state = jax.block_until_ready(c["init"](job["keys"]))
    keys = jax.random.split(jax.random.key(3), seeds)
    result = {}
    for name in ("update", "collect"):
        if name not in c:
            continue
        jax.block_until_ready(c[name](state, keys))
        folder = f"{out_dir}/{name}"
        with jax.profiler.trace(folder):
            jax.block_until_ready(c[name](state, keys))
        files = glob.glob(f"{folder}/**/*.xplane.pb", recursive=True)
        if not files:
            continue
        data = jax.profiler.ProfileData.from_file(files[0])
        per_line: dict = defaultdict(lambda: defaultdict(float))
        on_device = any(plane.name.startswith("/device:") for plane in data.planes)
        for plane in data.planes:  # on a CPU the XLA ops are on the host's plane
            if not plane.name.startswith("/device:" if on_device else "/host:"):
                continue
            for line in plane.lines:
                for ev in line.events:
                    per_line[f"{plane.name} {line.name}"][ev.name] += ev.duration_ns / 1e6
        result[name] = {ln: sorted(evs.items(), key=lambda kv: -kv[1])[:top]
                        for ln, evs in per_line.items()}
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--exp", default="halfcheetah_target_velocity_inter")
    p.add_argument("--preset", default="paper")
    p.add_argument("--agent", default="hip")
    p.add_argument("--seeds", default="1,10")
    p.add_argument("--variants", default="base,bf16,unroll,envs4,envs16")
    p.add_argument("--programs", default=",".join(PROGRAMS))
    p.add_argument("--epoch-steps", type=int, default=100,
                   help="environment steps per environment per benchmark epoch")
    p.add_argument("--updates", type=int, default=10, help="updates per timed update scan")
    p.add_argument("--collect-steps", type=int, default=50, help="agent steps per collect scan")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--chunk-max-envs", type=int, default=16,
                   help="time the whole chunk only up to this many environments per seed")
    p.add_argument("--compile-workers", type=int, default=8, help="programs compiled at once")
    p.add_argument("--json", default=None)
    p.add_argument("--profile", default=None, metavar="DIR")
    p.add_argument("--dry-run", action="store_true", help="tiny preset, short scans (CPU)")
    p.add_argument("overrides", nargs="*")
    args = p.parse_args(argv)
    if args.dry_run:
        args.preset, args.updates, args.collect_steps, args.repeats = "tiny", 2, 4, 1
        args.epoch_steps = 8
    hip_jax.enable_compilation_cache()
    which_all = tuple(x for x in args.programs.split(",") if x)
    bad = [x for x in which_all if x not in PROGRAMS]
    if bad:
        p.error(f"--programs: unknown {bad}: allowed {PROGRAMS}")
    jobs = []
    for variant in filter(None, args.variants.split(",")):
        label = variant_label(variant)
        over = variant_overrides(variant)
        config = experiments.build(args.exp, args.agent, args.preset, args.overrides + over)
        full = Trainer(config)  # the run's epoch, for its train ratio (updates per env step)
        ratio = config.train.train_steps / (full.epoch_steps * config.env.action_repeat)
        steps = args.epoch_steps
        train_steps = max(1, round(ratio * steps))
        config = experiments.apply_overrides(config, [
            f"train.epoch_steps={steps}", f"train.train_steps={train_steps}",
            "train.eval_every=1"])
        trainer = Trainer(config)
        envs_only = label in NO_UPDATE or label.startswith("envs")
        skip = {"update", "evaluate"} if envs_only else set()  # as the baseline's
        if config.train.num_envs > args.chunk_max_envs:
            skip.add("chunk")
        which = tuple(x for x in which_all if x not in skip)
        for seeds in (int(s) for s in args.seeds.split(",")):
            if label != "base" and seeds != max(int(s) for s in args.seeds.split(",")):
                continue  # levers at the largest seed count only; the baseline at every one
            jobs.append(dict(variant=label, overrides=over, seeds=seeds, trainer=trainer,
                             updates=args.updates, collect_steps=args.collect_steps,
                             **build_programs(trainer, seeds, args.updates, args.collect_steps,
                                              which)))
    t0 = time.perf_counter()
    flat = [(i, name, low) for i, job in enumerate(jobs) for name, low in job["lowered"].items()]
    done = compile_all([low for _, _, low in flat], args.compile_workers)
    for (i, name, _), (fn, sec) in zip(flat, done, strict=True):
        jobs[i].setdefault("compiled", {})[name] = fn
        jobs[i].setdefault("compile_s", {})[name] = sec
    print(f"compiled {len(flat)} programs in {time.perf_counter() - t0:.0f} s "
          f"({args.compile_workers} threads)", flush=True)
    rows, base_eval = [], {}
    for job in jobs:
        row = dict(variant=job["variant"], seeds=job["seeds"],
                   num_envs=job["trainer"].config.train.num_envs,
                   **measure(job, args.repeats, base_eval.get(job["seeds"])))
        if job["variant"] == "base" and "evaluate_s" in row:
            base_eval[job["seeds"]] = row["evaluate_s"]
        rows.append(row)
        print(json.dumps(row), flush=True)
    prof = None
    if args.profile:
        target = next((j for j in jobs if j["seeds"] >= 10 and j["variant"] == "base"), jobs[0])
        prof = profile(target, args.profile)
        for name, lines in prof.items():
            for line, evs in lines.items():
                print(f"\nprofile {name} ({target['seeds']} seeds), {line}: top ops, ms")
                for ev, ms in evs:
                    print(f"  {ms:9.3f}  {ev[:110]}")
    device = jax.devices()[0].device_kind
    cfg = jobs[0]["trainer"].config
    print(f"\n{args.exp}, preset {args.preset}, agent {args.agent}, {device}, "
          f"{datetime.date.today()}, commit {commit()}; batch {cfg.agent.batch_size}x"
          f"{cfg.agent.seq_len}, horizon {cfg.agent.horizon}; benchmark epoch "
          f"{args.epoch_steps} env steps per env with the paper's 100 updates per 1,000\n")
    print("| variant | seeds | envs/seed | update ms | collect ms/step | collect env steps/s "
          "| evaluate s | chunk s | projection min (10 seeds x 1M) |")
    print("|---|---|---|---|---|---|---|---|---|")
    fmt = lambda r, k, f: (format(r[k], f) if k in r and r[k] is not None
                           and not (isinstance(r[k], float) and math.isnan(r[k])) else "-")
    for r in rows:
        print(f"| {r['variant']} | {r['seeds']} | {r['num_envs']} | {fmt(r, 'update_ms', '.1f')} "
              f"| {fmt(r, 'collect_ms_per_step', '.2f')} "
              f"| {fmt(r, 'collect_env_steps_per_s', ',.0f')} | {fmt(r, 'evaluate_s', '.2f')} "
              f"| {fmt(r, 'chunk_s', '.2f')} | {fmt(r, 'projection_min', ',.0f')} |")
    best = min((r for r in rows if r["seeds"] >= 10 and "projection_min" in r),
               key=lambda r: r["projection_min"], default=None)
    if best is not None:
        print(f"\nProjection: {best['projection_min']:.0f} min for 10 seeds x 1M env steps "
              f"(HiP-Dreamer, paper train ratio, {best['num_envs']} envs per seed, variant "
              f"{best['variant']}) on {device}, commit {commit()}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(device=device, date=str(datetime.date.today()), commit=commit(),
                           exp=args.exp, preset=args.preset, argv=sys.argv[1:], rows=rows,
                           profile=prof), f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
