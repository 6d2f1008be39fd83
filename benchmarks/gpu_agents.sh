#!/usr/bin/env bash
# The GPU check of the trainer (issue 4): paper preset, HalfCheetah with inter-episodic target
# velocity, 3 agents x 3 seeds, as far as fits in MINUTES minutes. The three agents run as three
# processes on the one GPU at once (each seeds-vmapped program is latency-bound), then the sweep
# statistics are computed from whatever the runs reached.
# Usage (on the GPU machine): bash benchmarks/gpu_agents.sh OUT_DIR MINUTES [key=value ...]
set -u
out=${1:?out dir}; minutes=${2:-8}; shift 2 || true
exp=halfcheetah_target_velocity_inter
mkdir -p "$out"
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.3
for agent in hip vanilla oracle; do
  timeout "$((minutes * 60))" python -m hip_jax.run --exp $exp --agent $agent --seeds 3 \
    --preset paper --out "$out/sweep/$agent" --no-progress "$@" > "$out/$agent.log" 2>&1 &
done
wait
python -m hip_jax.plot "$out/sweep" --title "$exp (paper preset, partial)" || true
for agent in hip vanilla oracle; do
  echo "== $agent"; grep -v "warp\|GLFW\|warn" "$out/$agent.log" | tail -3
  for s in 0 1 2; do
    python - "$out/sweep/$agent/seed_$s/metrics.jsonl" <<'PY'
import json, sys
try:
    recs = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
except (OSError, json.JSONDecodeError):
    recs = []
evals = [(r["env_steps"], round(r["eval_return"], 1)) for r in recs if r.get("eval_return") is not None]
print(sys.argv[1].split("/")[-2], "epochs", len(recs), "evals", evals)
PY
  done
done
