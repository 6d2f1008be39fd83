#!/usr/bin/env bash
# Issue 30 item 3's owed runs on one GPU in one device call (NOTES.md GPU row 8), two lanes of
# studies/gpu_train_ratio.sh at once: (a) cheetah_run v3_r4, v3_r4_len64, v3_r4_size1m to 100k
# (resumed when called again on the warm machine), (b) v3_r16 on cheetah_run to 6k env steps, the
# CPU path's budget (studies/cpu_train_ratio.sh), which is all the choice rule's (b) reads
# (pendulum_swingup's v3_r16 ran on an H100 on 2026-12-24: train-ratio/h100/).
#   OUT=... bash studies/gpu_train_ratio_owed.sh     (the device tool sets OUT)
# Carry [".whl", ".gpu_snapshot"] with DreamerV3's scores file in .gpu_snapshot/. Env: LA, LB (each
# lane's LIMIT, default 430 s), R16=0 to leave lane (b) out (once it is done).
set -u
cd "$(dirname "$0")/.."
mkdir -p "$OUT"
S=.gpu_snapshot/dmc_proprio-dreamerv3.json.gz
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2> /dev/null
INSTALL_ONLY=1 bash studies/gpu_train_ratio.sh "$OUT" $S || exit 3  # once, before the lanes
LIMIT=${LA:-430} RUNS=/tmp/tr TASKS=cheetah_run PARALLEL=3 bash studies/gpu_train_ratio.sh \
  "$OUT/a" $S v3_r4,v3_r4_len64,v3_r4_size1m > "$OUT/a.log" 2>&1 &
if [ "${R16:-1}" = 1 ]; then
  LIMIT=${LB:-430} RUNS=/tmp/tr16 TASKS=cheetah_run PARALLEL=1 ENV_STEPS=6000 \
    bash studies/gpu_train_ratio.sh "$OUT/b" $S v3_r16 > "$OUT/b.log" 2>&1 &
fi
wait
tail -n 25 "$OUT/a.log"; [ -f "$OUT/b.log" ] && tail -n 25 "$OUT/b.log"
