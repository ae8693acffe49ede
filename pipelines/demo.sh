#!/usr/bin/env bash
# The demo on built-in defaults, into ./example/ (replaced each run):
#   1. a small synthetic before/after pair with known truth, labelled, with its summary;
#   2. a two-tree simulated orchard (2D walls, Elshof and Gaia), built into a
#      versioned tree dataset (labels, skeletons, cuts), and that dataset's summary;
#   3. the holistic method and one baseline over that dataset (two base poses), and their report.
set -euo pipefail
out="${1:-example}"
mkdir -p "$out"
prune-data make-example "$out/pair" --overwrite
prune-data label "$out/pair/before.laz" "$out/pair/after.laz" --overwrite
echo "labelled cloud: $out/pair/before.labels.laz (prune_label: 1 removed, 0 kept, 255 not tree)"
echo "sidecar:        $out/pair/before.labels.laz.json"
echo
prune-data synth --out "$out/orchard" --trees 2 --structure mixed --overwrite
prune-data dataset build "$out/orchard" --out "$out/trees.lance" --overwrite
prune-data dataset show "$out/trees.lance"
prune-data dataset log "$out/trees.lance"
echo
rm -rf "$out/runs"
prune-eval run --method holistic --dataset "$out/trees.lance" --bases 1,5 --timeout 10 --out "$out/runs"
prune-eval run --method vamp-rrtc-pbs --dataset "$out/trees.lance" --bases 1,5 --timeout 10 --out "$out/runs"
prune-eval report "$out"/runs/2*_* -o "$out/report" --overwrite
echo "report: $out/report/report.md; recording: prune-eval view $out/runs/latest"
