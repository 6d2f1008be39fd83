"""Training throughput of the jitted trainer: environment steps/s and gradient updates/s.

    python benchmarks/train_throughput.py --exp halfcheetah_target_velocity_inter --preset paper \
        --seeds 1,10 --agents hip,vanilla,oracle --chunks 2 [key=value overrides]

For each (agent, number of seeds) it compiles the vmapped chunk (``eval_every`` epochs and one
evaluation), runs ``--chunks`` of them after a warm-up chunk and reports the median chunk time,
environment steps/s (collection and evaluation steps of all seeds), gradient updates/s (world
model + behaviour updates of all seeds) and the compile time. Prints a markdown table with the
device, date and commit; ``--json`` writes the raw numbers.
"""

from __future__ import annotations

import argparse
import datetime
import json
import statistics
import sys
import time

import jax
from _common import commit, compile_all

import hip_jax
from hip_jax import experiments
from hip_jax.runner import seed_keys
from hip_jax.train import Trainer


def prepare(config, seeds: int):
    """Lowers the vmapped ``init`` and ``chunk`` of ``config`` for ``seeds`` seeds."""
    trainer = Trainer(config)
    keys = seed_keys(seeds)
    init = jax.jit(jax.vmap(trainer.init)).lower(keys)
    state = jax.eval_shape(jax.vmap(trainer.init), keys)
    active = trainer.active_epochs(0)
    chunk = jax.jit(jax.vmap(trainer.chunk, in_axes=(0, None))).lower(state, active)
    return dict(config=config, trainer=trainer, seeds=seeds, keys=keys, active=active,
                lowered=(init, chunk))


def compile_jobs(jobs: list, workers: int) -> None:
    """Compiles every job's two programs in one thread pool (into the job dicts)."""
    done = compile_all([low for job in jobs for low in job["lowered"]], workers)
    for i, job in enumerate(jobs):
        (job["init"], job["init_compile_s"]), (job["chunk"], job["compile_s"]) = \
            done[2 * i:2 * i + 2]


def measure(job: dict, chunks: int, warmup: int = 1) -> dict:
    config, trainer, seeds = job["config"], job["trainer"], job["seeds"]
    t0 = time.perf_counter()
    state = jax.block_until_ready(job["init"](job["keys"]))
    init_s = time.perf_counter() - t0
    compiled = job["chunk"]
    for _ in range(warmup):
        state, m = compiled(state, job["active"])
        jax.block_until_ready(m)
    times = []
    for _ in range(chunks):
        t0 = time.perf_counter()
        state, m = compiled(state, job["active"])
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t0)
    t = config.train
    sec = statistics.median(times)
    epochs = int(job["active"].sum())
    collect = epochs * t.num_envs * trainer.epoch_steps * config.env.action_repeat
    evaluate = t.eval_episodes * trainer.episode_steps * config.env.action_repeat
    updates = epochs * t.train_steps * t.num_envs
    return dict(seeds=seeds, chunk_s=sec, init_s=init_s, compile_s=job["compile_s"],
                init_compile_s=job["init_compile_s"],
                env_steps_per_s=seeds * (collect + evaluate) / sec,
                collect_steps_per_s=seeds * collect / sec,
                updates_per_s=seeds * updates / sec, seed_updates_per_s=updates / sec,
                eval_return=float(jax.device_get(m["eval"]["eval_return"]).mean()))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--exp", default="halfcheetah_target_velocity_inter")
    p.add_argument("--preset", default="paper")
    p.add_argument("--agents", default="hip")
    p.add_argument("--seeds", default="1,10")
    p.add_argument("--chunks", type=int, default=2)
    p.add_argument("--warmup", type=int, default=1, help="untimed chunks after compiling")
    p.add_argument("--compile-workers", type=int, default=4, help="programs compiled at once")
    p.add_argument("--json", default=None)
    p.add_argument("overrides", nargs="*")
    args = p.parse_args(argv)
    hip_jax.enable_compilation_cache()
    jobs = []
    for agent in args.agents.split(","):
        config = experiments.build(args.exp, agent, args.preset, args.overrides)
        for seeds in (int(s) for s in args.seeds.split(",")):
            jobs.append(dict(agent=agent, **prepare(config, seeds)))
    t0 = time.perf_counter()
    compile_jobs(jobs, args.compile_workers)
    print(f"compiled {2 * len(jobs)} programs in {time.perf_counter() - t0:.0f} s", flush=True)
    rows = []
    for job in jobs:
        row = dict(agent=job["agent"], **measure(job, args.chunks, args.warmup))
        rows.append(row)
        print(json.dumps(row), flush=True)
    device = jax.devices()[0].device_kind
    t = config.train
    print(f"\n{args.exp}, preset {args.preset}, {device}, {datetime.date.today()}, commit "
          f"{commit()}; per seed: {t.num_envs} envs, {t.train_steps * t.num_envs} updates and "
          f"{t.eval_every} epochs per chunk, batch {config.agent.batch_size}x"
          f"{config.agent.seq_len}, horizon {config.agent.horizon}\n")
    print("| agent | seeds | chunk s | env steps/s | updates/s (all seeds) | compile s "
          "(chunk, init) | init (prefill) s |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['agent']} | {r['seeds']} | {r['chunk_s']:.2f} | {r['env_steps_per_s']:,.0f} "
              f"| {r['updates_per_s']:,.1f} | {r['compile_s']:.0f}, {r['init_compile_s']:.0f} "
              f"| {r['init_s']:.1f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(device=device, date=str(datetime.date.today()), commit=commit(),
                           exp=args.exp, preset=args.preset, rows=rows), f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
