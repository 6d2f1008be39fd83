"""cup_2 to 78k: the rule at the compared step and at every evaluation, returns per skill
against standing still, last-three average, per-seed scores, diagnostics.
Usage: python analyze.py STUDY_DIR (the folder of the agents hip, vanilla, oracle)"""
import json, sys
from pathlib import Path
import numpy as np
from hip_jax.report.analysis import interval_estimate

root = Path(sys.argv[1]); agents = ["hip", "vanilla", "oracle"]
T = ["catch", "spin"]
def load(a):
    return [[json.loads(l) for l in open(root / a / f"seed_{s}" / "metrics.jsonl")] for s in range(5)]
logs = {a: load(a) for a in agents}
def evals(log, key="eval_return"):
    return {r["env_steps"]: r[key] for r in log if r.get(key) is not None}
common = min(max(evals(l)) for a in agents for l in logs[a])
steps = sorted(set.intersection(*[set(evals(l)) for a in agents for l in logs[a]]))
print(f"compared at {common} env steps (largest evaluation every seed of every agent reached); "
      f"{len(steps)} common evaluations")
def at(a, key, step):
    return np.asarray([evals(l, key)[step] for l in logs[a]], float)
def fmt(x):
    e = interval_estimate(x); return f"{e.point:.1f} [{e.low:.1f}, {e.high:.1f}]"
keys = (["eval_return", "eval_return_median", "eval_return_still"]
        + [f"{k}[{t}]" for t in T for k in ("eval_return", "eval_return_still", "eval_action_abs")]
        + ["eval_reward_mse", "eval_action_abs"])
for a in agents:
    print(f"\n{a}:")
    for k in keys + (["task_r2", "task_r2_in_sample"] if a == "hip" else []):
        x = at(a, k, common); print(f"  {k}: IQM {fmt(x)}  per seed {np.round(x, 2).tolist()}")
    last3 = np.mean([at(a, "eval_return", s) for s in steps[-3:]], axis=0)
    print(f"  last-three average ({steps[-3:]}): IQM {fmt(last3)} per seed {np.round(last3, 1).tolist()}")
    for k in ("imag_action_abs", "imag_action_sat", "actor_std", "reward_mse"):
        x = [[r[k] for r in l if r.get(k) is not None and r["env_steps"] <= common] for l in logs[a]]
        if all(x):
            x = np.asarray([v[-1] for v in x])
            print(f"  {k} (last epoch <= {common}): mean {x.mean():.3f} per seed {np.round(x, 3).tolist()}")
    for t in T:
        beat = at(a, f"eval_return[{t}]", common) > at(a, f"eval_return_still[{t}]", common)
        print(f"  seeds above standing still at {t}: {int(beat.sum())} of 5")
print("\nthe rule at every evaluation (HiP-Dreamer's and the Oracle's CIs above vanilla's, apart):")
held = []
for s in steps:
    e = {a: interval_estimate(at(a, "eval_return", s)) for a in agents}
    ok = all(e[a].low > e["vanilla"].high for a in ("hip", "oracle"))
    rev = any(e["vanilla"].low > e[a].high for a in ("hip", "oracle"))
    held.append(ok)
    print(f"  {s}: " + "  ".join(f"{a} {e[a].point:.0f} [{e[a].low:.0f},{e[a].high:.0f}]" for a in agents)
          + ("  APART" if ok else "") + ("  REVERSED (vanilla above one)" if rev else ""))
print(f"rule held at {sum(held)} of {len(held)} evaluations")
