"""A claim study's figures recomputed from its per-seed ``metrics.jsonl`` (issue 29's rule):

    python studies/claim_analysis.py rule DIR        # the rule at the compared step and at every
                                                     # evaluation, per task level, diagnostics
    python studies/claim_analysis.py robust DIR STEP # the rule over 1,000 bootstrap seeds, and
                                                     # exact permutation tests against vanilla

``DIR`` holds ``hip``, ``vanilla`` and ``oracle``, each with ``seed_0`` ... ``seed_4``. The task
levels (``eval_return[<level>]``) are read from the metrics, so one script serves every entry.
"""

from __future__ import annotations

import itertools
import json
import sys
from pathlib import Path

import numpy as np

from hip_jax.report.analysis import interval_estimate, iqm

AGENTS = ("hip", "vanilla", "oracle")
SEEDS = 5


def load(root: Path) -> dict:
    return {a: [[json.loads(line) for line in open(root / a / f"seed_{s}" / "metrics.jsonl")]
                for s in range(SEEDS)] for a in AGENTS}


def evals(log: list, key: str = "eval_return") -> dict:
    return {r["env_steps"]: r[key] for r in log if r.get(key) is not None}


def fmt(x) -> str:
    e = interval_estimate(x)
    return f"{e.point:.1f} [{e.low:.1f}, {e.high:.1f}]"


def rule(root: Path) -> None:
    logs = load(root)
    first = next(r for r in logs["hip"][0] if r.get("eval_return") is not None)
    levels = [k[len("eval_return["):-1] for k in first if k.startswith("eval_return[")]
    common = min(max(evals(log)) for a in AGENTS for log in logs[a])
    steps = sorted(set.intersection(*[set(evals(log)) for a in AGENTS for log in logs[a]]))
    print(f"compared at {common} env steps (largest evaluation every seed of every agent "
          f"reached); {len(steps)} common evaluations")

    def at(a, key, step):
        return np.asarray([evals(log, key)[step] for log in logs[a]], float)

    keys = (["eval_return", "eval_return_median", "eval_return_still"]
            + [f"{k}[{t}]" for t in levels
               for k in ("eval_return", "eval_return_still", "eval_action_abs")]
            + ["eval_reward_mse", "eval_action_abs"])
    for a in AGENTS:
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
            print(f"  seeds above standing still at {t}: {int(beat.sum())} of 5")
    print("\nthe rule at every evaluation (HiP-Dreamer's and the Oracle's CIs above vanilla's, "
          "apart):")
    held = []
    for s in steps:
        e = {a: interval_estimate(at(a, "eval_return", s)) for a in AGENTS}
        ok = all(e[a].low > e["vanilla"].high for a in ("hip", "oracle"))
        rev = any(e["vanilla"].low > e[a].high for a in ("hip", "oracle"))
        held.append(ok)
        print(f"  {s}: " + "  ".join(f"{a} {e[a].point:.0f} [{e[a].low:.0f},{e[a].high:.0f}]"
                                     for a in AGENTS)
              + ("  APART" if ok else "") + ("  REVERSED (vanilla above one)" if rev else ""))
    print(f"rule held at {sum(held)} of {len(held)} evaluations")


def robust(root: Path, step: int) -> None:
    logs = load(root)
    x = {a: np.asarray([evals(log)[step] for log in logs[a]]) for a in AGENTS}
    held = {"hip": 0, "oracle": 0, "both": 0}
    for seed in range(1000):
        e = {a: interval_estimate(v, seed=seed) for a, v in x.items()}
        h, o = (e[a].low > e["vanilla"].high for a in ("hip", "oracle"))
        held["hip"] += h
        held["oracle"] += o
        held["both"] += h and o
    print(f"at {step}: of 1,000 bootstrap seeds, HiP apart from vanilla in {held['hip']}, "
          f"Oracle in {held['oracle']}, both in {held['both']}")
    for a in ("hip", "oracle"):
        pooled = np.concatenate([x[a], x["vanilla"]])
        obs = iqm(x[a]) - iqm(x["vanilla"])
        diffs = [iqm(pooled[list(c)]) - iqm(np.delete(pooled, list(c)))
                 for c in itertools.combinations(range(2 * SEEDS), SEEDS)]
        p = np.mean(np.asarray(diffs) >= obs - 1e-9)
        print(f"{a} vs vanilla: IQM difference {obs:.1f}; exact one-sided permutation p = "
              f"{p:.4f} ({int(round(p * 252))}/252); {a} seeds above vanilla's best "
              f"({x['vanilla'].max():.1f}): {int((x[a] > x['vanilla'].max()).sum())} of 5")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "rule":
        rule(Path(sys.argv[2]))
    elif len(sys.argv) == 4 and sys.argv[1] == "robust":
        robust(Path(sys.argv[2]), int(sys.argv[3]))
    else:
        sys.exit(__doc__)
