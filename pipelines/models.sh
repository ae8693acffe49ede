#!/usr/bin/env bash
# Imported orchard models with proposed cuts, through to an evaluation and a report:
#   every cylinder model (CearLab QSM text, TreeQSM CSV) or AdTree skeleton PLY in MODELS goes
#   into a dataset with the pruning rule engine's proposed cuts (--structure), then the holistic
#   method and the two-stage VAMP baseline run on all of it (no true tree: execution collides
#   against the model), and the report is written.
# Usage: pipelines/models.sh MODELS [OUT] [STRUCTURE] [BASES] [TIMEOUT]
#   e.g. pipelines/models.sh ../shared/data/qsm_models example-models spindle 0-7 30
set -euo pipefail
models="${1:?usage: pipelines/models.sh MODELS [OUT] [STRUCTURE] [BASES] [TIMEOUT]}"
out="${2:-example-models}"
structure="${3:-spindle}"
bases="${4:-0-7}"
timeout="${5:-30}"
rm -rf "$out/trees.lance" "$out/runs"
mkdir -p "$out"
shopt -s nullglob
for model in "$models"/*.txt "$models"/*.csv "$models"/*.ply; do
    id=$(basename "${model%.*}" | tr 'A-Z' 'a-z' | tr -c 'a-z0-9\n' '_')
    prune-data dataset import-model "$model" --tree-id "$id" --structure "$structure" --propose-cuts \
        --dataset "$out/trees.lance"
done
for method in holistic vamp-rrtc-pbs; do
    prune-eval run --method "$method" --dataset "$out/trees.lance" --bases "$bases" --timeout "$timeout" --out "$out/runs"
done
prune-eval report "$out"/runs/2*_* -o "$out/report" --overwrite
