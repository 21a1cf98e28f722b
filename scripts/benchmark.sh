#!/usr/bin/env bash
# The benchmark in one command: generate the test data (3 categories, 2 views per object, 128 px;
# deterministic for SEED, so a rerun reuses complete samples), then run every method, baseline and
# ablation with `img2cad evaluate` twice:
#   - the procedural test split, on the styles training and the library saw -> docs/results/
#   - the held-out styles (data.dataset.HELDOUT_STYLES), which nothing was built from, from a
#     dataset of their own (HELDOUT_SEED) -> docs/results/heldout/
# Environment: N objects per category (about 10 % land in the test split; N=200 with SEED=80 gives
# 26/25/25 test objects, about 20 of them in training styles), HELDOUT_N, HELDOUT_SEED, HELDOUT_LIMIT
# (held-out objects per category), SEED, WORKERS, DATA, HELDOUT_DATA, OUT. Extra arguments go to both
# `img2cad evaluate` runs (e.g. --limit 3 for a quick look, --structure gt, --config FILE).
set -euo pipefail
cd "$(dirname "$0")/.."
N=${N:-200}
SEED=${SEED:-80}
WORKERS=${WORKERS:-2}
DATA=${DATA:-out/benchmark/data}
HELDOUT_N=${HELDOUT_N:-240}
HELDOUT_SEED=${HELDOUT_SEED:-90}
HELDOUT_LIMIT=${HELDOUT_LIMIT:-20}
HELDOUT_DATA=${HELDOUT_DATA:-out/benchmark/heldout}
OUT=${OUT:-docs/results}
IMG2CAD=.venv/bin/img2cad
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
start=$(date +%s)
for category in chair table storagefurniture; do
    "$IMG2CAD" data generate --category "$category" -n "$N" --seed "$SEED" --views 2 --size 128 \
        --workers "$WORKERS" --out "$DATA/$category"
    "$IMG2CAD" data generate --category "$category" -n "$HELDOUT_N" --seed "$HELDOUT_SEED" --views 2 --size 128 \
        --workers "$WORKERS" --out "$HELDOUT_DATA/$category"
done
generated=$(date +%s)
"$IMG2CAD" evaluate --data "$DATA/chair" --data "$DATA/table" --data "$DATA/storagefurniture" --split test \
    --styles training --workers "$WORKERS" --out "$OUT" "$@"
"$IMG2CAD" evaluate --data "$HELDOUT_DATA/chair" --data "$HELDOUT_DATA/table" --data "$HELDOUT_DATA/storagefurniture" \
    --split all --styles heldout --limit "$HELDOUT_LIMIT" \
    --train-data "$DATA/chair" --train-data "$DATA/table" --train-data "$DATA/storagefurniture" \
    --workers "$WORKERS" --out "$OUT/heldout" "$@"
end=$(date +%s)
echo "benchmark: data $((generated - start)) s, evaluation $((end - generated)) s, total $((end - start)) s" >&2
