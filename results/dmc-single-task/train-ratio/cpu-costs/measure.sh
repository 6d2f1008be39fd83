#!/bin/bash
# Issue 30 item 3: the CPU cost of each variant's programs (update, collection, evaluation),
# 3 seeds, smoke preset, on quiet cores (2026-12-23 the study of item 2 was paused with SIGSTOP
# meanwhile). From the repository root:  bash results/dmc-single-task/train-ratio/cpu-costs/measure.sh [OUT]
set -eux
OUT=${1:-results/dmc-single-task/train-ratio/cpu-costs}
V3="agent.model=dreamerv3;agent.behavior=dreamerv3"
VARS="v1_v3tanh:agent.behavior=dreamerv3_tanh,v3:$V3,v3_len64:$V3;agent.seq_len=64,v3_size1m:$V3;agent.deter_size=512;agent.hidden_size=64;agent.units=64;agent.stoch_size=32;agent.latent_classes=4"
for T in pendulum_swingup cheetah_run; do
  python benchmarks/train_throughput.py --exp $T --preset smoke --agent vanilla --seeds 3 \
    --variants "$VARS" --programs update,collect,evaluate --updates 10 --collect-steps 50 \
    --repeats 3 --json "$OUT/$T.json"
done
