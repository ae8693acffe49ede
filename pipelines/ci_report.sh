#!/usr/bin/env bash
# The small comparison CI runs on every push: all eight methods on the built-in example dataset
# (two simulated trees, made on first use), two base poses, at most four cuts per tree, short
# timeouts; the runs go to reports/ci/runs/, the report to reports/ci/report/ and into the log.
set -euo pipefail
out="${1:-reports/ci}"
# this script's own folder of runs, made anew each time
rm -rf "$out/runs"
mkdir -p "$out/runs"
for method in ompl-rrtc ompl-rrtc-pbs vamp-rrtc vamp-rrtc-pbs ae1 ae2 holistic holistic-plus; do
    prune-eval run --method "$method" --bases 1,5 --max-cuts 4 --timeout 5 --workers 2 --record failures --out "$out/runs"
done
prune-eval report "$out"/runs/2*_* -o "$out/report" --overwrite
cat "$out/report/report.md"
