#!/bin/bash
# The REINFORCE-baseline dedupe (bbf2f6a) timed against the commit before it, one process after
# another in turn (before, after, before, ...), nothing else running; each process times 3
# repeats of a 20-update scan (HiP-Dreamer, 5 seeds vmapped, smoke preset, dreamerv3_tanh).
# Usage: bash dedupe_time.sh BEFORE_CHECKOUT AFTER_CHECKOUT OUT_DIR [ROUNDS]
# (run from a checkout with .venv; the JSON of each process lands in OUT_DIR/dedupe_<side>_<i>.json)
before=${1:?checkout of d3083c3}; after=${2:?checkout of bbf2f6a or later}; out=${3:?out dir}
rounds=${4:-6}
mkdir -p "$out"
for i in $(seq 1 "$rounds"); do
  for side in before after; do
    root=$before; [ "$side" = after ] && root=$after
    echo "== $side round $i $(date -u +%T)"
    PYTHONPATH=$root/src .venv/bin/python "$root/benchmarks/train_throughput.py" \
      --exp halfcheetah_target_velocity_signed_pair_inter --preset smoke --agent hip --seeds 5 \
      --variants base --programs update --updates 20 --repeats 3 \
      --json "$out/dedupe_${side}_$i.json" agent.behavior=dreamerv3_tanh 2>&1 | grep "^| base"
  done
done
