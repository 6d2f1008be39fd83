#!/usr/bin/env bash
# A claim study's runs (studies/README.md; issue 29's rule, read by studies/claim_analysis.py): the
# three agents of one registry entry side by side on the machine's cores, each one process of
# SEEDS vmapped seeds, smoke preset, to STEPS env steps, the same overrides for all three.
#   bash studies/claim_study.sh OUT EXP STEPS [OVERRIDE ...]
# e.g. (issue 30 item 4, results/dmc-multitask-v3model/README.md):
#   KEEP=results/dmc-multitask-v3model/pendulum_2 bash studies/claim_study.sh /work/dmcv3/pendulum_2 \
#     pendulum_2 50000 train.eval_episodes=8 agent.model=dreamerv3 agent.behavior=dreamerv3
# OUT/<agent> are the run folders; the same command resumes them (a run folder that exists is
# continued). A SIGTERM or SIGINT passes on to the runs (each checkpoints its chunk and stops);
# the script then exits 143. Env: AGENTS (default "hip vanilla oracle"), SEEDS (default 5), PRESET
# (default smoke), PYTHON, KEEP: a folder that survives the machine (in the repository): when a run
# ends, finished or stopped, its config.json, done.json, log and per-seed metrics.jsonl are copied
# to KEEP/<agent>/, and an agent whose KEEP/<agent>/done.json exists is not run again. Then, once
# every agent is done: claim_analysis.py rule and robust on OUT (the verdict, to OUT/analysis.md).
set -u
out=${1:?usage: claim_study.sh OUT EXP STEPS [OVERRIDE ...]}
exp=${2:?usage: claim_study.sh OUT EXP STEPS [OVERRIDE ...]}
steps=${3:?usage: claim_study.sh OUT EXP STEPS [OVERRIDE ...]}
shift 3
cd "$(dirname "$0")/.."
py=${PYTHON:-python3}
mkdir -p "$out" ${KEEP:+"$KEEP"}
pids=() names=()
trap 'for p in "${pids[@]}"; do kill -TERM "$p" 2> /dev/null; done' TERM INT
for a in ${AGENTS:-hip vanilla oracle}; do
  if [ -n "${KEEP:-}" ] && [ -f "$KEEP/$a/done.json" ]; then
    echo "$(date -u +%FT%TZ) $a: done in $KEEP, skipped"
    [ -e "$out/$a" ] || ln -s "$(cd "$KEEP/$a" && pwd)" "$out/$a"  # for the analysis
    continue
  fi
  echo "$(date -u +%FT%TZ) $a: $exp to $steps env steps"
  $py -m hip_jax.run --exp "$exp" --agent "$a" --seeds "${SEEDS:-5}" --preset "${PRESET:-smoke}" \
    --out "$out/$a" --no-progress "train.env_steps=$steps" "$@" > "$out/$a.log" 2>&1 &
  pids+=($!) names+=("$a")
done
rc_all=0
for i in "${!pids[@]}"; do
  a=${names[$i]}
  while :; do  # a trapped signal ends a wait early: wait again until the run has exited
    wait "${pids[$i]}"; rc=$?
    kill -0 "${pids[$i]}" 2> /dev/null || break
  done
  echo "$(date -u +%FT%TZ) $a: rc=$rc"
  [ "$rc" = 0 ] || rc_all=$rc
  [ -n "${KEEP:-}" ] && bash studies/keep_run.sh "$out" "$a" "$KEEP"
done
[ "$rc_all" = 0 ] || exit "$rc_all"
{ $py studies/claim_analysis.py rule "$out" && $py studies/claim_analysis.py robust "$out" "$steps"; } \
  | tee "$out/analysis.md"
