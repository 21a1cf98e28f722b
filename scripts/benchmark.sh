#!/usr/bin/env bash
# The benchmark in one command: generate the test data (3 categories, 2 views per object, 128 px;
# deterministic for SEED, so a rerun reuses complete samples), then run every method, baseline and
# ablation with `img2cad evaluate`, writing docs/results/ (README.md, results.json, figures).
# Environment: N objects per category (about 10 % land in the test split; N=200 with SEED=80 gives
# 26/25/25 test objects), SEED, WORKERS, DATA, OUT. Extra arguments go to `img2cad evaluate`
# (e.g. --limit 3 for a quick look, --structure gt, --config FILE).
set -euo pipefail
cd "$(dirname "$0")/.."
N=${N:-200}
SEED=${SEED:-80}
WORKERS=${WORKERS:-2}
DATA=${DATA:-out/benchmark/data}
OUT=${OUT:-docs/results}
IMG2CAD=.venv/bin/img2cad
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
start=$(date +%s)
for category in chair table storagefurniture; do
    "$IMG2CAD" data generate --category "$category" -n "$N" --seed "$SEED" --views 2 --size 128 \
        --workers "$WORKERS" --out "$DATA/$category"
done
generated=$(date +%s)
"$IMG2CAD" evaluate --data "$DATA/chair" --data "$DATA/table" --data "$DATA/storagefurniture" --split test \
    --workers "$WORKERS" --out "$OUT" "$@"
end=$(date +%s)
echo "benchmark: data $((generated - start)) s, evaluation $((end - generated)) s, total $((end - start)) s" >&2
