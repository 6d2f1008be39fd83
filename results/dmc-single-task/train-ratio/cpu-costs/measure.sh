#!/bin/bash
# issue 30 item 3: CPU cost of each variant, the study paused (SIGSTOP) meanwhile
set -x
V3="agent.model=dreamerv3;agent.behavior=dreamerv3"
VARS="v1_v3tanh:agent.behavior=dreamerv3_tanh,v3:$V3,v3_len64:$V3;agent.seq_len=64,v3_size1m:$V3;agent.deter_size=512;agent.hidden_size=64;agent.units=64;agent.stoch_size=32;agent.latent_classes=4"
for T in pendulum_swingup cheetah_run; do
  PYTHONPATH=/work/clones/s18/src /work/main/.venv/bin/python benchmarks/train_throughput.py --exp $T --preset smoke --agent vanilla --seeds 3 --variants "$VARS" --programs update,collect,evaluate --updates 10 --collect-steps 50 --repeats 3 --json /work/perf/tr_cost/$T.json
done
