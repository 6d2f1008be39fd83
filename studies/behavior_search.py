"""The behaviour search (results/behavior-search/): Dreamer v1's actor against the options of
DreamerV2/V3.

    python studies/behavior_search.py OUT --stage 1 [--jobs 2] [--variants a,b]
    python studies/behavior_search.py OUT --stage 2 --variants a,b,c [--jobs 1]
    python studies/behavior_search.py OUT --stage 3 --variants v1,v3_tanh
    python studies/behavior_search.py OUT --stage 4 --variants v1,v3_tanh [--preset paper]
    python studies/behavior_search.py OUT --stage 4 --variants v1,v3_tanh --extend
        # the same, going on from stage 3's run folders copied into OUT/stage4/ first
    python studies/behavior_search.py OUT --report     # tables only (README.md's rows)

Every run is ``python -m hip_jax.run`` on the reduced pair entry
(``halfcheetah_target_velocity_pair_inter``: target 0 or 2 m/s per episode), the Oracle agent
(the task is given, so only behaviour learning is tested), smoke preset, 4 fixed evaluation
episodes (targets 0, 2, 0, 2). Stage 1: seed 0, 22k env steps (5 chunks). Stage 2: seeds 0-2
(vmapped), 42k env steps (10 chunks). Stage 3 (the longer budget): seeds 0-2, 100k env steps
(25 chunks), for the paper's behaviour and stage 2's best. Stage 4: the same two, seeds 0-2,
200k env steps (on the GPU: ``studies/gpu_behavior.sh``), with the smoke preset and, side by
side, the paper preset (its networks and training; episodes of 500 steps and 4 fixed evaluation
episodes, so that the same success line applies, and the paper's 100 updates per 1,000 env
steps: folder ``stage4-paper``). The variants and the budgets were
fixed before any curve of their stage was seen (results/behavior-search/README.md).

Success: at target 0 a return better than -100 per 500-step episode with mean
|a| below 0.5, at target 2 better than standing still (-1,000).

Writes OUT/stage<k>/<variant>/ (run folders), OUT/stage<k>/<variant>.log and
OUT/stage<k>/table.md (one row per variant: the final evaluation per target and the actor's
diagnostics of the last epoch).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

from hip_jax.runs import children

EXP = "halfcheetah_target_velocity_pair_inter"
VARIANTS: dict[str, list[str]] = {
    # Dreamer v1, the paper's behaviour
    "v1": [],
    # one change at a time from v1
    "v1_reward_action": ["agent.reward_action=true"],
    "v1_trunc": ["agent.actor_dist=trunc_normal"],
    # DreamerV2's continuous actor: truncated normal, dynamics gradient, entropy 1e-4
    "v2": ["agent.behavior=dreamerv2"],
    "v2_mix": ["agent.behavior=dreamerv2", "agent.actor_grad=both", "agent.actor_grad_mix=0.1"],
    # DreamerV3's actor: bounded normal, REINFORCE, return normalisation, entropy 3e-4
    "v3": ["agent.behavior=dreamerv3"],
    "v3_dynamics": ["agent.behavior=dreamerv3", "agent.actor_grad=dynamics"],
    "v3_mix": ["agent.behavior=dreamerv3", "agent.actor_grad=both", "agent.actor_grad_mix=0.1"],
    "v3_tanh": ["agent.behavior=dreamerv3", "agent.actor_dist=tanh_normal"],
    "v3_reward_action": ["agent.behavior=dreamerv3", "agent.reward_action=true"],
}
STAGES = {1: dict(seeds=1, env_steps=22_000), 2: dict(seeds=3, env_steps=42_000),
          3: dict(seeds=3, env_steps=100_000), 4: dict(seeds=3, env_steps=200_000)}
# what a preset other than smoke keeps fixed, so that the success line (per 500-step episode,
# targets 0, 2, 0, 2) means the same; epoch_steps=1000 keeps the paper's train ratio (100
# updates per 1,000 env steps) with the shorter episodes
PRESET_FIXED = ["train.episode_length=500", "train.epoch_steps=1000", "train.eval_episodes=4"]
DIAGNOSTICS = ("imag_action_abs", "imag_action_sat", "actor_std", "imag_outward",
               "imag_outward_value", "imag_grad_reward", "imag_grad_value")


def command(out: Path, variant: str, stage: int, agent: str = "oracle", preset: str = "smoke",
            env_steps: int | None = None, extend: bool = False) -> list[str]:
    s = STAGES[stage]
    fixed = [] if preset == "smoke" else PRESET_FIXED
    return [sys.executable, "-m", "hip_jax.run", "--exp", EXP, "--agent", agent, "--preset",
            preset, "--seeds", str(s["seeds"]), "--out", str(out / variant), "--no-progress",
            *(["--extend"] if extend else []),
            f"train.env_steps={env_steps or s['env_steps']}", *fixed, *VARIANTS[variant]]


def run_all(out: Path, variants: list[str], stage: int, jobs: int, preset: str = "smoke",
            env_steps: int | None = None, extend: bool = False) -> None:
    out.mkdir(parents=True, exist_ok=True)
    pending, running = list(variants), []
    while pending or running:
        while pending and len(running) < jobs:
            v = pending.pop(0)
            log = open(out / f"{v}.log", "w")
            cmd = command(out, v, stage, preset=preset, env_steps=env_steps, extend=extend)
            log.write(" ".join(cmd) + "\n")
            log.flush()
            running.append((v, children.popen(cmd, stdout=log, stderr=subprocess.STDOUT),
                            time.time(), log))
            print(f"started {v}", flush=True)
        time.sleep(5)
        for item in list(running):
            v, proc, t0, log = item
            if proc.poll() is not None:
                log.close()
                running.remove(item)
                print(f"finished {v}: rc={proc.returncode} in {time.time() - t0:.0f} s",
                      flush=True)
        write_table(out, variants)


def _records(folder: Path) -> dict[int, list[dict]]:
    out = {}
    for seed_dir in sorted(folder.glob("seed_*")):
        path = seed_dir / "metrics.jsonl"
        if path.exists():
            lines = path.read_text().splitlines()
            recs = []
            for line in lines:
                try:
                    recs.append(json.loads(line))
                except json.JSONDecodeError:
                    pass
            out[int(seed_dir.name.split("_")[1])] = recs
    return out


def _mean(values) -> float:
    values = [v for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    return sum(values) / len(values) if values else float("nan")


def summarise(folder: Path) -> dict | None:
    """The final evaluation (mean over seeds) and the last epoch's diagnostics of a run."""
    runs = _records(folder)
    if not runs:
        return None
    evals = {s: [r for r in recs if r.get("eval_return") is not None] for s, recs in runs.items()}
    if not all(evals.values()):
        return None
    last = {s: e[-1] for s, e in evals.items()}
    row = dict(env_steps=min(int(r["env_steps"]) for r in last.values()),
               seeds=len(last), eval_return=_mean(r["eval_return"] for r in last.values()),
               per_seed=[round(r["eval_return"], 1) for r in last.values()],
               seconds=_mean(sum(r.get("chunk_seconds") or 0 for r in recs)
                             for recs in runs.values()))
    for t in ("0", "2"):
        for key in ("eval_return", "eval_action_abs", "eval_return_still"):
            row[f"{key}[{t}]"] = _mean(r.get(f"{key}[target_velocity={t}]")
                                       for r in last.values())
    for key in DIAGNOSTICS:
        row[key] = _mean(recs[-1].get(key) for recs in runs.values())
    row["success"] = (row["eval_return[0]"] > -100 and row["eval_action_abs[0]"] < 0.5
                      and row["eval_return[2]"] > row["eval_return_still[2]"])
    return row


def write_table(out: Path, variants: list[str]) -> str:
    lines = ["| variant | env steps | seeds | final return (per seed) "
             "| target 0: return, mean abs(a) | target 2: return, mean abs(a) "
             "| imag abs(a), frac > 0.99 | actor std | outward (value part) "
             "| grad value / reward | success | minutes |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for v in variants:
        r = summarise(out / v)
        if r is None:
            lines.append(f"| {v} | (no evaluation yet) |" + " |" * 10)
            continue
        ratio = r["imag_grad_value"] / r["imag_grad_reward"] if r["imag_grad_reward"] else math.nan
        lines.append(
            f"| {v} | {r['env_steps']} | {r['seeds']} | {r['eval_return']:.0f} "
            f"({', '.join(f'{x:.0f}' for x in r['per_seed'])}) | {r['eval_return[0]']:.0f}, "
            f"{r['eval_action_abs[0]']:.2f} | {r['eval_return[2]']:.0f}, "
            f"{r['eval_action_abs[2]']:.2f} | {r['imag_action_abs']:.2f}, "
            f"{r['imag_action_sat']:.2f} | {r['actor_std']:.2f} | {r['imag_outward']:+.2f} "
            f"({r['imag_outward_value']:+.2f}) | {ratio:.1f} | "
            f"{'yes' if r['success'] else 'no'} | {r['seconds'] / 60:.1f} |")
    still = [summarise(out / v) for v in variants]
    still = [s for s in still if s]
    text = "\n".join(lines) + "\n"
    if still:
        text += (f"\nStanding still on the same episodes: target 0 "
                 f"{still[0]['eval_return_still[0]']:.0f}, target 2 "
                 f"{still[0]['eval_return_still[2]']:.0f}.\n")
    (out / "table.md").write_text(text)
    return text


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out")
    p.add_argument("--stage", type=int, choices=sorted(STAGES), default=1)
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--preset", choices=("smoke", "paper", "tiny"), default="smoke",
                   help="smoke (every stage so far); paper; tiny only to check the script")
    p.add_argument("--env-steps", type=int, default=None,
                   help="another budget than the stage's (to check the script)")
    p.add_argument("--extend", action="store_true",
                   help="continue the run folders already in OUT/stage<k> (an earlier stage's, "
                   "copied there) to this stage's budget: the same metrics as fresh runs")
    p.add_argument("--report", action="store_true", help="write the table only")
    a = p.parse_args(argv)
    variants = [v for v in a.variants.split(",") if v]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        print(f"unknown variant(s) {bad}: allowed {list(VARIANTS)}", file=sys.stderr)
        return 2
    if a.jobs < 1:
        print(f"--jobs {a.jobs}: allowed an integer >= 1", file=sys.stderr)
        return 2
    if a.env_steps is not None and a.env_steps < 1:
        print(f"--env-steps {a.env_steps}: allowed an integer >= 1", file=sys.stderr)
        return 2
    out = Path(a.out) / (f"stage{a.stage}" + ("" if a.preset == "smoke" else f"-{a.preset}"))
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    if not a.report:
        run_all(out, variants, a.stage, a.jobs, a.preset, a.env_steps, a.extend)
    print(write_table(out, variants))
    return 0


if __name__ == "__main__":
    sys.exit(main())
