#!/usr/bin/env bash
# Lab ToF frames with a camera calibration, through to a report:
#   FRAMES holds before.png / after.png (16-bit depth), their intrinsics (before.json,
#   after.json: fx, fy, cx, cy, depth scale) and camera poses (before_T_world_camera.json,
#   after_T_world_camera.json). Without FRAMES, the simulator makes one ToF pair first.
#   The pair is labelled into a dataset (with its skeleton and cuts), then the holistic method
#   and a baseline run on it, and the report is written.
# Usage: pipelines/tof.sh [OUT] [FRAMES]
set -euo pipefail
out="${1:-example-tof}"
frames="${2:-}"
if [ -z "$frames" ]; then
    prune-data synth --trees 1 --sensor tof --out "$out/sim" --overwrite
    frames="$out/sim/r0_t00"
fi
prune-data label "$frames/before.png" "$frames/after.png" \
    --intrinsics "$frames/before.json" --intrinsics-after "$frames/after.json" \
    --transform "$frames/before_T_world_camera.json" --transform-after "$frames/after_T_world_camera.json" \
    -o "$out/labels.laz" --dataset "$out/trees.lance" --tree-id tof_0 --overwrite
rm -rf "$out/runs"
prune-eval run --method holistic --dataset "$out/trees.lance" --bases 1,5 --timeout 10 --out "$out/runs"
prune-eval run --method vamp-rrtc-pbs --dataset "$out/trees.lance" --bases 1,5 --timeout 10 --out "$out/runs"
prune-eval report "$out"/runs/2*_* -o "$out/report" --overwrite
