#!/usr/bin/env bash
# Issue 30 item 3's report and choice (results/dmc-single-task/train-ratio/README.md): every run
# of the train-ratio study in one folder of links, wherever it ran, then dmc_single_task.py
# --report-only --cpu-costs (OUT/dmc_single_task.md and .png, OUT/cpu_time.md with the rule's
# choice). `v3` is item 2's H200 run (results/dmc-single-task/h200/<task>/v3); each other variant
# is taken from the first of RUNS... that holds it (a CPU path's OUT, the kept H200 folders).
#   bash studies/train_ratio_report.sh OUT SCORES RUNS...
# e.g. bash studies/train_ratio_report.sh /tmp/trr SCORES /work/trcpu \
#        results/dmc-single-task/train-ratio/h200 results/dmc-single-task/train-ratio/h100
set -u
out=${1:?usage: train_ratio_report.sh OUT SCORES RUNS...}
scores=${2:?usage: train_ratio_report.sh OUT SCORES RUNS...}
shift 2
cd "$(dirname "$0")/.."
py=${PYTHON:-python3}
tasks=pendulum_swingup,cheetah_run
others="v3_r4 v3_r16 v3_r4_len64 v3_r4_size1m"  # beside v3, the base
rm -rf "$out" && mkdir -p "$out"
owed=()  # runs missing or unfinished: the choice then reads only part of the study
# a run without done.json that still reached its budget: every seed's last record at the config's
# train.env_steps (a run stopped by a signal after its last chunk, before the runner let it finish)
reached() {
  $py - "$1" <<'PY'
import json, pathlib, sys
run = pathlib.Path(sys.argv[1])
budget = json.loads((run / "config.json").read_text())["config"]["train"]["env_steps"]
seeds = sorted(run.glob("seed_*/metrics.jsonl"))
last = [json.loads(p.read_text().splitlines()[-1])["env_steps"] for p in seeds if p.read_text().strip()]
sys.exit(0 if seeds and len(last) == len(seeds) and min(last) >= budget else 1)
PY
}
for task in ${tasks//,/ }; do
  mkdir -p "$out/$task"
  ln -s "$PWD/results/dmc-single-task/h200/$task/v3" "$out/$task/v3"
  for v in $others; do
    for root in "$@"; do
      src=$(cd "$root" && pwd)/$task/$v
      if [ -f "$src/config.json" ]; then ln -s "$src" "$out/$task/$v"; echo "$task $v: $src"; break; fi
    done
    if [ ! -e "$out/$task/$v" ]; then owed+=("$task $v (no run)")
    elif [ ! -f "$out/$task/$v/done.json" ] && ! reached "$out/$task/$v"; then
      owed+=("$task $v (not finished)")
    fi
  done
done
$py studies/dmc_single_task.py "$out" --dreamerv3-scores "$scores" --report-only \
  --tasks $tasks --variants "v3,${others// /,}" --cpu-costs results/dmc-single-task/train-ratio/cpu-costs \
  || exit
if [ ${#owed[@]} -gt 0 ]; then
  echo "PROVISIONAL: the choice above reads only the runs there are; owed: ${owed[*]}"
  echo "PROVISIONAL: ${owed[*]}" >> "$out/cpu_time.md"
fi
