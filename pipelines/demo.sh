#!/usr/bin/env bash
# The demo on built-in defaults: make a small synthetic before/after pair with known
# truth, label it, and print the summary. Outputs go to ./example/ (replaced each run).
set -euo pipefail
out="${1:-example}"
prune-data make-example "$out" --overwrite
prune-data label "$out/before.laz" "$out/after.laz" --overwrite
echo
echo "labelled cloud: $out/before.labels.laz (prune_label: 1 removed, 0 kept, 255 not tree)"
echo "sidecar:        $out/before.labels.laz.json"
