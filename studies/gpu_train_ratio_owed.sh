#!/usr/bin/env bash
# Issue 30 item 3 (a)'s owed runs on one GPU (NOTES.md GPU row 8; train-ratio/README.md, last
# section): the return at 100k env steps of the variants that have not reached it, two lanes of
# studies/gpu_train_ratio.sh at once, both resumed when called again on the warm machine:
#   (a) one cheetah_run variant, alone (VARIANT, default v3_r16; v3_r4 and v3_r4_size1m reached
#       100k on the CPU, where v3_r4_len64 goes on from its CPU-path folder):
#       three cheetah_run runs sharing an H200 made chunks of 54-93 s and stopped at 42-66k when
#       the session's device budget ran out (2026-12-25), and run folders go with the machine;
#   (b) pendulum_swingup v3_r16 to 100k (it ran to 6k only, the choice's budget, on an H100).
#   OUT=... bash studies/gpu_train_ratio_owed.sh     (the device tool sets OUT)
# Carry [".whl", ".gpu_snapshot"] with DreamerV3's scores file in .gpu_snapshot/. Env: VARIANT,
# LA, LB (each lane's LIMIT, default 430 s), R16=0 to leave lane (b) out (once it is done),
# CKPT=1 to bring back each lane's run folder with its latest checkpoint as OUT/ck/LANE.tgz.NN
# (parts of 16 MB, under the device tool's file limit; the tarball holds no older checkpoints), to be
# resumed elsewhere: cat OUT/ck/a.tgz.* | tar -xz -C DIR gives DIR/tr/TASK/VARIANT.
# Resuming such parts on a later machine: the tracked tree (~43 MB) leaves no room to carry the
# wheels and a checkpoint in one call (64 MiB), so each call takes what fits in .gpu_up/ (one
# part, without .whl once the wheels are installed) and this script first copies .gpu_up/* to
# /tmp/up, which stays while the machine is warm: the calls before the last one are
#   mkdir -p /tmp/up && cp .gpu_up/* /tmp/up/    (carry [".whl"] in the first, [".gpu_up"] after)
# and a lane whose run folder is not there yet is unpacked from /tmp/up/LANE.tgz.* first.
set -u
cd "$(dirname "$0")/.."
mkdir -p "$OUT"
S=.gpu_snapshot/dmc_proprio-dreamerv3.json.gz
declare -A RUNS_OF=([a]=/tmp/tr [b]=/tmp/tr16)  # each lane's run folders
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2> /dev/null
if [ -d .gpu_up ]; then mkdir -p /tmp/up && cp .gpu_up/* /tmp/up/; fi
for lane in a b; do
  runs=${RUNS_OF[$lane]}
  if [ ! -d $runs ] && ls /tmp/up/$lane.tgz.* > /dev/null 2>&1; then
    cat /tmp/up/$lane.tgz.* | tar -xz -C /tmp || exit 4
    echo "lane $lane: unpacked $(ls -d $runs/*/*/checkpoints/*)"
  fi
done
INSTALL_ONLY=1 bash studies/gpu_train_ratio.sh "$OUT" $S || exit 3  # once, before the lanes
LIMIT=${LA:-430} RUNS=${RUNS_OF[a]} TASKS=cheetah_run PARALLEL=1 bash studies/gpu_train_ratio.sh \
  "$OUT/a" $S "${VARIANT:-v3_r16}" > "$OUT/a.log" 2>&1 &
if [ "${R16:-1}" = 1 ]; then
  LIMIT=${LB:-430} RUNS=${RUNS_OF[b]} TASKS=pendulum_swingup PARALLEL=1 \
    bash studies/gpu_train_ratio.sh "$OUT/b" $S v3_r16 > "$OUT/b.log" 2>&1 &
fi
wait
if [ "${CKPT:-}" = 1 ]; then
  mkdir -p "$OUT/ck"
  for lane in a b; do
    runs=${RUNS_OF[$lane]}
    [ -d $runs ] || continue
    # every checkpoint folder but the newest of its run, left out of the tarball
    old=$(for c in $runs/*/*/checkpoints; do
      ls "$c" | sort -n | head -n -1 | sed "s|^|--exclude=${c#/tmp/}/|"; done)
    tar -C /tmp -czf - $old "$(basename $runs)" \
      | split -b 16000000 -d - "$OUT/ck/$lane.tgz."
  done
  ls -la "$OUT/ck"
fi
tail -n 25 "$OUT/a.log"; [ -f "$OUT/b.log" ] && tail -n 25 "$OUT/b.log"
