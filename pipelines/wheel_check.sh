#!/usr/bin/env bash
# The wheel, installed as a user would: `python -m build` makes it; a clean venv with only the
# core (no extras) makes an example pair and labels it, and `prune-eval` there names the extra
# it needs; the same venv with the eval and ray extras finds the shipped URDF and IK weights.
# Prints the core install's size. Everything goes into a temporary folder, deleted at the end.
#   usage: pipelines/wheel_check.sh [PYTHON]     (PYTHON: the interpreter that builds; python3)
set -euo pipefail
python="${1:-python3}"
here="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
export PIP_NO_CACHE_DIR=1

"$python" -m build --wheel --outdir "$work/dist" "$here" >"$work/build.log" 2>&1 || { tail -n 30 "$work/build.log"; exit 1; }
wheel="$(ls "$work"/dist/*.whl)"
echo "wheel: $(basename "$wheel") ($(du -h "$wheel" | cut -f1))"

"$python" -m venv "$work/venv"
"$work/venv/bin/pip" install -q --upgrade pip
"$work/venv/bin/pip" install -q "$wheel"
echo "core install: $(du -sh "$work/venv" | cut -f1) (the venv with pip and the core's dependencies)"
for module in torch pybullet ompl frankik rerun ray; do
    if "$work/venv/bin/python" -c "import $module" 2>/dev/null; then echo "the core pulled in $module" >&2; exit 1; fi
done
cd "$work"  # the commands run outside the checkout, on the installed package
venv/bin/prune-data make-example ex --density 15000
venv/bin/prune-data label ex/before.laz ex/after.laz
test -s ex/before.labels.laz
venv/bin/prune-eval info
if venv/bin/prune-eval report ex -o rep 2>err.txt; then echo "prune-eval ran without its extra" >&2; exit 1; fi
grep -q "needs the 'eval' extra: pip install 'prune-toolchain\[eval\]'" err.txt || { cat err.txt >&2; exit 1; }
echo "without the eval extra: $(cat err.txt)"

venv/bin/pip install -q "torch==2.13.0"   # the CPU build (a plain torch would take a CUDA one)
venv/bin/pip install -q "$wheel[eval,ray]"
venv/bin/prune-eval info --strict
venv/bin/python -c "from prune_eval.collision import SIMD_LEVEL; print('checker build:', SIMD_LEVEL)"
echo "wheel check passed"
