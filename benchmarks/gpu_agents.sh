#!/usr/bin/env bash
# (timeout --foreground: GNU timeout otherwise signals the whole process group too, so the run
# may see two SIGTERMs and stop at once, losing its chunk.)
# The GPU study of one experiment: the paper preset (or $PRESET), the three
# agents x SEEDS seeds, as far as fits in MINUTES minutes. The three agents run as three
# processes on the one GPU at once (each seeds-vmapped program is latency-bound), then the sweep
# statistics are computed from whatever the runs reached. The runs go through the seed mesh
# (`--devices all`), the code path of several GPUs.
# Usage (on the GPU machine):
#   [PRESET=smoke] bash benchmarks/gpu_agents.sh OUT_DIR MINUTES [EXP [SEEDS [key=value ...]]]
# (default EXP halfcheetah_target_velocity_inter, SEEDS 5, PRESET paper). The
# study with the adopted behaviour:
#   PRESET=smoke bash benchmarks/gpu_agents.sh OUT 8 halfcheetah_target_velocity_pair_inter 5 \
#     agent.behavior=dreamerv3_tanh train.env_steps=200000
# Writes into OUT_DIR only a few flat files: the agents' logs, curves.png, summary.csv,
# final_table.md, final_table_common.md (at the step every seed reached) and metrics.tgz
# (every seed's metrics.jsonl, each run's config.json and, once it finished, done.json). With
# RUNS=DIR the run folders live in DIR (default: a fresh temporary folder), so that a second
# call on the same warm machine continues the runs (a run folder that exists is resumed) instead
# of starting over.
set -u
report=${1:?out dir}; minutes=${2:-8}; shift 2 || true
exp=${1:-halfcheetah_target_velocity_inter}; shift || true
seeds=${1:-5}; shift || true
preset=${PRESET:-paper}
out=${RUNS:-$(mktemp -d)}
mkdir -p "$out"
mkdir -p "$report"
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.3
for agent in hip vanilla oracle; do
  timeout --foreground -k 90 "$((minutes * 60))" python -m hip_jax.run --exp $exp --agent $agent --seeds "$seeds" \
    --preset "$preset" --devices all --out "$out/sweep/$agent" --no-progress "$@" >> "$out/$agent.log" 2>&1 &
done
wait
python -m hip_jax.plot "$out/sweep" --title "$exp ($preset preset, partial, $(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | head -1))" || true
cp "$out"/*.log "$report"/ 2>/dev/null
cp "$out"/sweep/curves.png "$out"/sweep/summary.csv "$out"/sweep/final_table.md "$report"/ 2>/dev/null
# the agents stop at different points when the time is up: the table at equal budget too
python -m hip_jax.plot "$out/sweep" --at-step common --out "$out/common/curves.png" &&
  cp "$out"/common/final_table.md "$report"/final_table_common.md
# the files studies/keep_run.sh keeps of a run (config.json, done.json, per-seed metrics.jsonl)
rm -rf "$out/keep"
for agent in hip vanilla oracle; do bash studies/keep_run.sh "$out/sweep" "$agent" "$out/keep/sweep" > /dev/null; done
tar czf "$report/metrics.tgz" -C "$out/keep" sweep
for agent in hip vanilla oracle; do
  echo "== $agent"; grep -v "warp\|GLFW\|warn" "$out/$agent.log" | tail -3
  for s in $(seq 0 $((seeds - 1))); do
    python - "$out/sweep/$agent/seed_$s/metrics.jsonl" <<'PY'
import json, sys
try:
    recs = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
except (OSError, json.JSONDecodeError):
    recs = []
evals = [(r["env_steps"], round(r["eval_return"], 1), round(r.get("eval_return_still") or 0, 1),
          None if r.get("task_r2") is None else round(r["task_r2"], 2))
         for r in recs if r.get("eval_return") is not None]
print(sys.argv[1].split("/")[-2], "epochs", len(recs),
      "evals (env_steps, return, standing still, task_r2)", evals)
PY
  done
done
