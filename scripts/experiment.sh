#!/usr/bin/env bash
# One row of a docs/results.md table: train an experiment, predict the test split, score it on the subsets
# ("all" is the whole split). Usage: scripts/experiment.sh CONFIG DATA OUT [SEED] [LOCAL_PRIORS.npz]
# Writes OUT/ (checkpoint, log.jsonl), OUT/test-pred.json.gz, OUT/test-subsets.json and
# OUT/wall.txt (training and prediction seconds).
set -euo pipefail
cd "$(dirname "$0")/.."
cfg=$1 data=$2 out=$3 seed=${4:-0} local=${5:-}
pd=.venv/bin/priordrive
lp=(); [ -n "$local" ] && lp=(--local-priors "$local")
mkdir -p "$out"
t0=$SECONDS
$pd train --config "$cfg" --data "$data" --out "$out" --seed "$seed" --no-progress "${lp[@]}"
t1=$SECONDS
$pd predict --weights "$out" --data "$data" --split test --out "$out/test-pred.json.gz" "${lp[@]}"
t2=$SECONDS
$pd bench subsets --data "$data" --pred "$out/test-pred.json.gz" --out "$out/test-subsets.json" > /dev/null
printf 'train_s %d\npredict_s %d\n' $((t1 - t0)) $((t2 - t1)) | tee "$out/wall.txt"
