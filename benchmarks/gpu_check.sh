#!/usr/bin/env bash
# The GPU check: every throughput figure of benchmarks/RESULTS.md that needs a GPU, in
# one script, each program timed alone, programs compiled on parallel threads.
#
#   bash benchmarks/gpu_check.sh OUT [--dry-run] [--part all|train|envs]
#
# Parts (in this order):
#   train: benchmarks/train_throughput.py on the paper preset (HiP-Dreamer, HalfCheetah target
#          velocity): the update, the collection rate, an evaluation and the whole chunk for 1 and
#          10 seeds, for the baseline and each lever (bf16, unroll, 4/16/64 environments per
#          seed), the projection for 10 seeds x 1M env steps, a jax.profiler trace (top device
#          ops of one update scan and one collection scan); then the baseline's update and
#          collection again in a process with XLA's command buffers for while loops
#          (--xla_gpu_enable_command_buffer=+WHILE --xla_gpu_graph_min_graph_size=1).
#   envs:  benchmarks/env_throughput.py (the three robots at 1, 64, 1024, 8192 environments) and
#          benchmarks/dmc_throughput.py (DMC cup and pendulum at 1, 1024, 8192).
# Writes into OUT only flat files (at most 8 come back from a device call): gpu_check.log,
# train.md, train.json, train_cmdbuf.md, train_cmdbuf.json, env.md, dmc.md.
# --dry-run: tiny shapes and few steps, to check the whole script on a CPU.
# Start it on the GPU machine after installing the carried wheels (../shared/device/wheels.sh).
set -u
out=${1:?usage: gpu_check.sh OUT [--dry-run] [--part all|train|envs]}
shift
dry=0
part=all
while [ $# -gt 0 ]; do
  case "$1" in
    --dry-run) dry=1 ;;
    --part) part=${2:?--part needs all, train or envs}; shift ;;
    *) echo "gpu_check.sh: unknown argument $1" >&2; exit 2 ;;
  esac
  shift
done
case "$part" in all|train|envs) ;; *) echo "gpu_check.sh: --part $part: allowed all, train, envs" >&2; exit 2 ;; esac
cd "$(dirname "$0")/.."
mkdir -p "$out"
export PYTHONUNBUFFERED=1
export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
py=${PYTHON:-python3}
logf="$out/gpu_check.log"
log() { echo "== $(date +%T) $*" | tee -a "$logf"; }
run() {  # run LIMIT_S OUTFILE command...: time-limited, output to OUTFILE, status logged
  local limit=$1 file=$2; shift 2
  local t0=$SECONDS
  timeout "$limit" "$@" > "$file" 2>&1
  local rc=$?
  log "rc=$rc in $((SECONDS - t0)) s: $*"
  grep -v "warp\|GLFW\|settotalmass" "$file" | tail -n 25 | tee -a "$logf"
}

log "start: part=$part dry=$dry"
$py - <<'PY' 2>&1 | grep -v warp | tee -a "$logf"
import jax, mujoco
print("jax", jax.__version__, "devices", jax.devices(), "mujoco", mujoco.__version__)
PY
command -v nvidia-smi > /dev/null && nvidia-smi --query-gpu=name,memory.total,clocks.sm,clocks.max.sm \
  --format=csv 2>&1 | tee -a "$logf"

if [ $dry = 1 ]; then
  train_args=(--dry-run --seeds 1,2 --variants base,envs4 --compile-workers 2)
  cmdbuf_args=(--dry-run --seeds 2 --variants base --programs update,collect --compile-workers 2)
  env_args=(--robots hopper --batches 1,4 --steps 5 --repeats 1 --compile-workers 2)
  dmc_args=(--domains pendulum --batches 1,4 --steps 5 --repeats 1 --compile-workers 2)
  limits=(900 600 900 600)
else
  # a shorter prefill (1,000 env steps) than the paper's 5,000: it fills the replay for the
  # timings and costs seconds of latency-bound random steps per job; nothing timed depends on it
  train_args=(--seeds 1,10 --variants base,bf16,unroll,envs4,envs16,envs64 --repeats 2
              --compile-workers 16 --profile /tmp/hip_jax_profile train.seed_steps=1000)
  cmdbuf_args=(--seeds 10 --variants base --programs update,collect --compile-workers 16
               train.seed_steps=1000)
  env_args=(--batches 1,64,1024,8192 --steps 30 --repeats 2 --compile-workers 16)
  dmc_args=(--domains cup,pendulum --batches 1,1024,8192 --steps 30 --repeats 2 --compile-workers 16)
  limits=(400 120 240 120)
fi

if [ "$part" = all ] || [ "$part" = train ]; then
  run "${limits[0]}" "$out/train.md" $py benchmarks/train_throughput.py "${train_args[@]}" \
    --json "$out/train.json"
  XLA_FLAGS="${XLA_FLAGS:+$XLA_FLAGS }--xla_gpu_enable_command_buffer=+WHILE --xla_gpu_graph_min_graph_size=1" \
    run "${limits[1]}" "$out/train_cmdbuf.md" $py benchmarks/train_throughput.py "${cmdbuf_args[@]}" \
    --json "$out/train_cmdbuf.json"
fi
if [ "$part" = all ] || [ "$part" = envs ]; then
  run "${limits[2]}" "$out/env.md" $py benchmarks/env_throughput.py "${env_args[@]}" --out -
  run "${limits[3]}" "$out/dmc.md" $py benchmarks/dmc_throughput.py "${dmc_args[@]}"
fi
log "done"
