"""How robust the rule's verdict at the compared step is to the bootstrap's own draw: the rule
recomputed with 1,000 bootstrap seeds; and an exact permutation test of HiP vs vanilla."""
import json, sys, itertools
from pathlib import Path
import numpy as np
from hip_jax.report.analysis import interval_estimate, iqm
root = Path(sys.argv[1]); step = int(sys.argv[2])
def final(a):
    out = []
    for s in range(5):
        recs = [json.loads(l) for l in open(root / a / f"seed_{s}" / "metrics.jsonl")]
        out.append([r["eval_return"] for r in recs if r.get("eval_return") is not None and r["env_steps"] == step][0])
    return np.asarray(out)
x = {a: final(a) for a in ("hip", "vanilla", "oracle")}
held = {"hip": 0, "oracle": 0, "both": 0}
for seed in range(1000):
    e = {a: interval_estimate(v, seed=seed) for a, v in x.items()}
    h = e["hip"].low > e["vanilla"].high; o = e["oracle"].low > e["vanilla"].high
    held["hip"] += h; held["oracle"] += o; held["both"] += h and o
print(f"at {step}: of 1,000 bootstrap seeds, HiP apart from vanilla in {held['hip']}, Oracle in {held['oracle']}, both in {held['both']}")
for a in ("hip", "oracle"):
    pooled = np.concatenate([x[a], x["vanilla"]]); obs = iqm(x[a]) - iqm(x["vanilla"])
    diffs = [iqm(pooled[list(c)]) - iqm(np.delete(pooled, list(c))) for c in itertools.combinations(range(10), 5)]
    p = np.mean(np.asarray(diffs) >= obs - 1e-9)
    print(f"{a} vs vanilla: IQM difference {obs:.1f}; exact one-sided permutation p = {p:.4f} ({int(round(p*252))}/252); "
          f"{a} seeds above vanilla's best ({x['vanilla'].max():.1f}): {int((x[a] > x['vanilla'].max()).sum())} of 5")
