"""A claim study's figures recomputed from its per-seed ``metrics.jsonl`` (issue 29's rule):

    python studies/claim_analysis.py rule DIR        # the rule at the compared step and at every
                                                     # evaluation, per task level, diagnostics
    python studies/claim_analysis.py robust DIR STEP # the rule over 1,000 bootstrap seeds, and
                                                     # exact permutation tests against vanilla

``DIR`` holds ``vanilla`` and ``hip``, with ``oracle`` where the study ran it (issue 30's pair
check runs two agents), each with ``seed_0``, ``seed_1``, ... (as many as the study ran: five in
the claim studies, three in the pair check). The rule asks of every agent run but vanilla that
its CI lie above vanilla's. The task levels (``eval_return[<level>]``) are read from the metrics,
so one script serves every entry.
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np

from hip_jax.report.analysis import interval_estimate, iqm
from hip_jax.report.plots import find_runs

AGENTS = ("hip", "vanilla", "oracle")


def load(root: Path) -> dict:
    """``{agent: [per-seed records]}`` for the agents of ``AGENTS`` found in ``root`` (vanilla
    and hip required), seeds in order, as many as each folder holds (``report.plots.find_runs``
    reads them)."""
    runs = {r.agent: r for r in find_runs(root) if r.agent in AGENTS}
    if not {"hip", "vanilla"} <= set(runs):
        sys.exit(f"{root}: needs hip/ and vanilla/ run folders (found {sorted(runs)})")
    return {a: list(runs[a].records.values()) for a in AGENTS if a in runs}


def evals(log: list, key: str = "eval_return") -> dict:
    return {r["env_steps"]: r[key] for r in log if r.get(key) is not None}


def fmt(x) -> str:
    e = interval_estimate(x)
    return f"{e.point:.1f} [{e.low:.1f}, {e.high:.1f}]"


def rule(root: Path) -> None:
    logs = load(root)
    agents = list(logs)
    others = [a for a in agents if a != "vanilla"]
    first = next(r for r in logs["hip"][0] if r.get("eval_return") is not None)
    levels = [k[len("eval_return["):-1] for k in first if k.startswith("eval_return[")]
    common = min(max(evals(log)) for a in agents for log in logs[a])
    steps = sorted(set.intersection(*[set(evals(log)) for a in agents for log in logs[a]]))
    print(f"compared at {common} env steps (largest evaluation every seed of every agent "
          f"reached); {len(steps)} common evaluations")

    def at(a, key, step):
        return np.asarray([evals(log, key)[step] for log in logs[a]], float)

    keys = (["eval_return", "eval_return_median", "eval_return_still"]
            + [f"{k}[{t}]" for t in levels
               for k in ("eval_return", "eval_return_still", "eval_action_abs")]
            + ["eval_reward_mse", "eval_action_abs"])
    for a in agents:
        print(f"\n{a}:")
        for k in keys + (["task_r2", "task_r2_in_sample"] if a == "hip" else []):
            x = at(a, k, common)
            print(f"  {k}: IQM {fmt(x)}  per seed {np.round(x, 2).tolist()}")
        last3 = np.mean([at(a, "eval_return", s) for s in steps[-3:]], axis=0)
        print(f"  last-three average ({steps[-3:]}): IQM {fmt(last3)} per seed "
              f"{np.round(last3, 1).tolist()}")
        for k in ("imag_action_abs", "imag_action_sat", "actor_std", "reward_mse"):
            x = [[r[k] for r in log if r.get(k) is not None and r["env_steps"] <= common]
                 for log in logs[a]]
            if all(x):
                x = np.asarray([v[-1] for v in x])
                print(f"  {k} (last epoch <= {common}): mean {x.mean():.3f} per seed "
                      f"{np.round(x, 3).tolist()}")
        for t in levels:
            beat = at(a, f"eval_return[{t}]", common) > at(a, f"eval_return_still[{t}]", common)
            print(f"  seeds above standing still at {t}: {int(beat.sum())} of {len(beat)}")
    names = {"hip": "HiP-Dreamer's", "oracle": "the Oracle's"}
    print(f"\nthe rule at every evaluation ({' and '.join(names[a] for a in others)} "
          f"CI{'s' if len(others) > 1 else ''} above vanilla's, apart):")
    held = []
    for s in steps:
        e = {a: interval_estimate(at(a, "eval_return", s)) for a in agents}
        ok = all(e[a].low > e["vanilla"].high for a in others)
        rev = any(e["vanilla"].low > e[a].high for a in others)
        held.append(ok)
        print(f"  {s}: " + "  ".join(f"{a} {e[a].point:.0f} [{e[a].low:.0f},{e[a].high:.0f}]"
                                     for a in AGENTS if a in e)
              + ("  APART" if ok else "") + ("  REVERSED (vanilla above one)" if rev else ""))
    print(f"rule held at {sum(held)} of {len(held)} evaluations")


def robust(root: Path, step: int) -> None:
    logs = load(root)
    x = {a: np.asarray([evals(log)[step] for log in logs[a]]) for a in logs}
    others = [a for a in x if a != "vanilla"]
    held = dict.fromkeys([*others, "both"], 0)
    for seed in range(1000):
        e = {a: interval_estimate(v, seed=seed) for a, v in x.items()}
        apart = {a: e[a].low > e["vanilla"].high for a in others}
        for a in others:
            held[a] += apart[a]
        held["both"] += all(apart.values())
    names = {"hip": "HiP", "oracle": "Oracle"}
    print(f"at {step}: of 1,000 bootstrap seeds, "
          + ", ".join(f"{names[a]} apart from vanilla in {held[a]}" if i == 0 else
                      f"{names[a]} in {held[a]}" for i, a in enumerate(others))
          + (f", both in {held['both']}" if len(others) > 1 else ""))
    for a in others:
        pooled = np.concatenate([x[a], x["vanilla"]])
        obs = iqm(x[a]) - iqm(x["vanilla"])
        splits = list(itertools.combinations(range(len(pooled)), len(x[a])))
        diffs = [iqm(pooled[list(c)]) - iqm(np.delete(pooled, list(c))) for c in splits]
        p = np.mean(np.asarray(diffs) >= obs - 1e-9)
        print(f"{a} vs vanilla: IQM difference {obs:.1f}; exact one-sided permutation p = "
              f"{p:.4f} ({int(round(p * len(splits)))}/{len(splits)}); {a} seeds above "
              f"vanilla's best ({x['vanilla'].max():.1f}): "
              f"{int((x[a] > x['vanilla'].max()).sum())} of {len(x[a])}")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "rule":
        rule(Path(sys.argv[2]))
    elif len(sys.argv) == 4 and sys.argv[1] == "robust":
        robust(Path(sys.argv[2]), int(sys.argv[3]))
    else:
        sys.exit(__doc__)
