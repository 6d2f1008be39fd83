#!/usr/bin/env bash
# The behaviour search (results/behavior-search/), stage 4, on the GPU: the Oracle on the pair entry, v1 (the paper's
# behaviour) against v3_tanh (DreamerV3's objective on v1's tanh-Normal), seeds 0-2, 200k env
# steps, the smoke preset (as stages 1-3) and the paper preset side by side, all four runs at once
# on the one GPU, each cut at MINUTES minutes (a cut run reports its last evaluation; the table
# says how far it got). Designed before any of its curves (results/behavior-search/README.md).
#   bash studies/gpu_behavior.sh OUT [MINUTES] [--dry-run]
# Writes flat files into OUT: gpu_behavior.log, stage4.md, stage4-paper.md, metrics.tgz.
# --dry-run: the tiny preset and 1,200 env steps, to check the script on a CPU.
set -u
out=${1:?usage: gpu_behavior.sh OUT [MINUTES] [--dry-run]}
minutes=${2:-8}
dry=0
[ "${3:-}" = --dry-run ] && dry=1
cd "$(dirname "$0")/.."
mkdir -p "$out"
export PYTHONUNBUFFERED=1
export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.2
py=${PYTHON:-python3}
work=$(mktemp -d)
logf="$out/gpu_behavior.log"
{ echo "== $(date +%T) start minutes=$minutes dry=$dry"
  command -v nvidia-smi > /dev/null && nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
  $py -c "import jax; print('jax', jax.__version__, jax.devices())" 2>&1 | grep -v warp; } | tee -a "$logf"
if [ $dry = 1 ]; then
  presets=(tiny tiny); extra=(--env-steps 1200)
else
  presets=(smoke paper); extra=()
fi
pids=()
for i in 0 1; do
  p=${presets[$i]}
  # the second dry-run job writes its folder under another name, as the paper one does
  dest="$work/$i"
  timeout --signal=TERM --kill-after=30 "$((minutes * 60))" $py studies/behavior_search.py \
    "$dest" --stage 4 --variants v1,v3_tanh --jobs 2 --preset "$p" "${extra[@]}" \
    > "$work/search_$i.log" 2>&1 &
  pids+=($!)
done
wait "${pids[@]}"
for i in 0 1; do
  p=${presets[$i]}
  sub=stage4; [ "$p" = smoke ] || sub="stage4-$p"
  # the table from whatever the runs reached (a run stopped by the cut has its last evaluation)
  $py studies/behavior_search.py "$work/$i" --stage 4 --variants v1,v3_tanh --preset "$p" \
    --report > /dev/null 2>&1
  name=$([ $i = 0 ] && echo stage4 || echo stage4-paper)
  cp "$work/$i/$sub/table.md" "$out/$name.md" 2>/dev/null
  { echo "== $name ($p)"; tail -n 5 "$work/search_$i.log"; cat "$out/$name.md" 2>/dev/null
    for v in v1 v3_tanh; do echo "-- $v"; grep -v "warp\|GLFW" "$work/$i/$sub/$v.log" | tail -n 4; done
  } | tee -a "$logf"
done
tar czf "$out/metrics.tgz" -C "$work" $(cd "$work" && find . -name metrics.jsonl -o -name config.json -o -name '*.log')
echo "== $(date +%T) end" | tee -a "$logf"
