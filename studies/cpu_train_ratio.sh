#!/usr/bin/env bash
# Issue 30 item 3 on the CPU (results/dmc-single-task/train-ratio/README.md, "The choice on the
# CPU if no GPU comes"): each train-ratio variant of studies/dmc_single_task.py run to the last
# evaluation whose projected CPU time is within v3's for 100k env steps (the design's table),
# the runs the GPU has not made yet, in two lanes side by side on the two cores (each lane one
# run after another). The same command resumes: a run folder that exists is continued.
#   bash studies/cpu_train_ratio.sh OUT SCORES [LANE]
# OUT: the run folders (OUT/<task>/<variant>); SCORES: DreamerV3's
# scores/dmc_proprio-dreamerv3.json.gz. LANE (a or b) runs one lane in the foreground; without
# it both start in the background, logging to OUT/lane_<a|b>.log. A SIGTERM to a lane passes on
# to its run (which checkpoints its chunk and stops) and starts nothing more. Env: PYTHON; KEEP, a
# folder (e.g. results/dmc-single-task/train-ratio/cpu) that survives the machine: each run's
# per-seed metrics.jsonl, its config.json, done.json and log are copied there when it ends
# (finished or stopped), and a run whose KEEP/<task>/<variant>/done.json exists is not run again
# (a fresh machine has lost OUT, not what KEEP holds).
set -u
out=${1:?usage: cpu_train_ratio.sh OUT SCORES [LANE]}
scores=${2:?usage: cpu_train_ratio.sh OUT SCORES [LANE]}
cd "$(dirname "$0")/.."
py=${PYTHON:-python3}
# task:variant:env_steps, the design's budgets; lanes balanced by projected CPU hours (a 2.4 h,
# b 2.1 h alone; the two side by side take about twice that)
lane_a="cheetah_run:v3_r4:26000 cheetah_run:v3_r16:6000"  # pendulum_swingup v3_r16: the H100 (train-ratio/h100/)
lane_b="cheetah_run:v3_r4_size1m:30000 cheetah_run:v3_r4_len64:14000"
if [ $# -lt 3 ]; then
  mkdir -p "$out"
  for l in a b; do
    nohup bash "$0" "$out" "$scores" $l > "$out/lane_$l.log" 2>&1 &
    echo "lane $l: pid $!, log $out/lane_$l.log"
  done
  exit 0
fi
case $3 in a) runs=$lane_a ;; b) runs=$lane_b ;; *) echo "lane must be a or b" >&2; exit 2 ;; esac
stop=0 pid=
trap 'stop=1; [ -n "$pid" ] && kill -TERM "$pid"' TERM INT
for r in $runs; do
  IFS=: read -r task variant steps <<< "$r"
  [ $stop = 1 ] && break
  if [ -n "${KEEP:-}" ] && [ -f "$KEEP/$task/$variant/done.json" ]; then
    echo "$(date -u +%FT%TZ) $task $variant: done in $KEEP, skipped"; continue
  fi
  echo "$(date -u +%FT%TZ) $task $variant to $steps env steps"
  $py studies/dmc_single_task.py "$out" --dreamerv3-scores "$scores" --tasks "$task" \
    --variants "$variant" --seeds 3 --env-steps "$steps" --parallel 1 &
  pid=$!
  wait $pid; rc=$?
  if [ $stop = 1 ]; then wait $pid; rc=$?; fi  # a trapped signal ends the first wait early
  pid=
  echo "$(date -u +%FT%TZ) $task $variant: rc=$rc"
  [ -n "${KEEP:-}" ] && bash studies/keep_run.sh "$out" "$task/$variant" "$KEEP"
done
