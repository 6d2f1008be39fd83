#!/usr/bin/env bash
# Copy what makes a run's numbers recomputable into a folder that survives the machine (KEEP of
# studies/cpu_train_ratio.sh and studies/claim_study.sh): ROOT/RUN's config.json, done.json and
# per-seed metrics.jsonl, and ROOT/RUN.log, to KEEP/RUN/..., nothing else (no checkpoints).
#   bash studies/keep_run.sh ROOT RUN KEEP
set -u
root=${1:?usage: keep_run.sh ROOT RUN KEEP} run=${2:?usage: keep_run.sh ROOT RUN KEEP}
keep=${3:?usage: keep_run.sh ROOT RUN KEEP}
[ -d "$root/$run" ] || exit 0
mkdir -p "$keep"
keep=$(cd "$keep" && pwd)
cd "$root" || exit
{ find "$run" -maxdepth 2 \( -name metrics.jsonl -o -name config.json -o -name done.json \) \
    -print0; [ -f "$run.log" ] && printf '%s\0' "$run.log"; } | xargs -0 -r cp --parents -t "$keep"
echo "$(date -u +%FT%TZ) $run: kept in $keep"
