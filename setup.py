"""The compiled collision checker, built once per SIMD level: everything else is in pyproject.toml."""

import platform

from setuptools import Extension, setup

# The checker runs eight configurations per SIMD register, so AVX-512 (or AVX2) matters. Each
# level is its own library; prune_eval.collision loads the best one the CPU runs, so one wheel
# serves every x86-64 node. -fno-math-errno lets square roots vectorize; no fused multiply-adds
# (-ffp-contract=off), so every build rounds alike and a trial plans the same on any node.
FLAGS = ["-O3", "-std=c++17", "-fno-math-errno", "-ffp-contract=off"]
if platform.machine().lower() in ("x86_64", "amd64"):
    LEVELS = {"avx512": ["-march=x86-64-v4", "-mtune=generic"], "avx2": ["-march=x86-64-v3", "-mtune=generic"],
              "baseline": ["-march=x86-64", "-mtune=generic"]}
else:
    LEVELS = {"baseline": []}
setup(ext_modules=[Extension(f"prune_eval._fastcheck_{level}", sources=["prune_eval/_fastcheck.cpp"], language="c++",
                             extra_compile_args=FLAGS + flags) for level, flags in LEVELS.items()])
