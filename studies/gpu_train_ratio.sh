#!/usr/bin/env bash
# Issue 30 item 3 on a GPU (results/dmc-single-task/train-ratio/README.md; NOTES.md row 8): the
# train-ratio variants of studies/dmc_single_task.py on pendulum_swingup and cheetah_run, 3 seeds,
# 100k env steps, all runs at once on the one card. Meant for one call of the device tool, called
# again at once while the machine is warm: the run folders stay in RUNS (default /tmp/tr) and
# resume. The study is stopped by SIGTERM after LIMIT seconds (each run ends its chunk and writes
# a checkpoint), the runs still alive 100 s later are killed, then the run folders without
# checkpoints go to OUT/tr.tgz.
#   bash studies/gpu_train_ratio.sh OUT SCORES [VARIANTS]
# SCORES: DreamerV3's scores/dmc_proprio-dreamerv3.json.gz (the device has no network: carry it).
# VARIANTS default: the six runs that are not v3_r16 (NOTES.md row 8). Wheels in .whl/ (carried,
# ../shared/device/wheels.sh) are installed once into /tmp/site. Env: LIMIT (default 430 s),
# INSTALL_ONLY=1 (install the wheels, then stop), PARALLEL (default 6), TASKS (default
# pendulum_swingup,cheetah_run), ENV_STEPS (default 100000: the CPU path's shorter budgets,
# studies/cpu_train_ratio.sh, for rule (b) only), RUNS, PYTHON.
set -u
out=${1:?usage: gpu_train_ratio.sh OUT SCORES [VARIANTS]}
scores=${2:?usage: gpu_train_ratio.sh OUT SCORES [VARIANTS]}
variants=${3:-v3_r4,v3_r4_len64,v3_r4_size1m}
cd "$(dirname "$0")/.."
runs=${RUNS:-/tmp/tr}
py=${PYTHON:-python3}
if ls .whl/*.whl > /dev/null 2>&1 && [ ! -f /tmp/site/.installed ]; then
  $py -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target /tmp/site .whl/*.whl && touch /tmp/site/.installed || exit 3
fi
[ -n "${INSTALL_ONLY:-}" ] && exit 0  # the wheels only (gpu_train_ratio_owed.sh, before its lanes)
[ -d /tmp/site ] && export PYTHONPATH=/tmp/site
export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}" MUJOCO_GL=disable XLA_PYTHON_CLIENT_MEM_FRACTION=0.1
mkdir -p "$out"
command -v nvidia-smi > /dev/null && nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
git log --oneline -1 2> /dev/null; date -u
# --foreground: the signal goes to the study only, which passes one SIGTERM to each run (a second
# one would stop a run at once, losing its chunk).
timeout --foreground -s TERM -k 100 "${LIMIT:-430}" $py studies/dmc_single_task.py "$runs" \
  --dreamerv3-scores "$scores" --tasks "${TASKS:-pendulum_swingup,cheetah_run}" \
  --variants "$variants" \
  --seeds 3 --env-steps "${ENV_STEPS:-100000}" --parallel "${PARALLEL:-6}"
echo "study rc=$?"; date -u
# a study killed by -k: its runs get a second SIGTERM and stop at once (hip_jax.runs.children);
# the backstop for any left, which would hold the folders on a warm machine
pkill -9 -f -- "--out $runs/" && echo "killed the runs still alive"
for f in "$runs"/*/*.log; do echo "== $f"; tail -n 3 "$f"; done
tar -C "$(dirname "$runs")" -czf "$out/tr.tgz" --exclude='checkpoints' --exclude='*.npz' "$(basename "$runs")"
ls -la "$out"
