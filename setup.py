"""The compiled collision checker, built once per SIMD level: everything else is in pyproject.toml."""

import platform

from pybind11.setup_helpers import Pybind11Extension
from setuptools import setup

# The checker runs eight configurations per SIMD register, so AVX-512 (or AVX2) matters. Each
# level is its own module (_fastcheck_<level>, bound with pybind11); prune_eval.collision imports
# the best one the CPU runs, so one wheel serves every x86-64 node. -fno-math-errno lets square
# roots vectorize; no fused multiply-adds (-ffp-contract=off), so every build rounds alike and a
# trial plans the same on any node.
FLAGS = ["-O3", "-fno-math-errno", "-ffp-contract=off", "-Wno-psabi"]
if platform.machine().lower() in ("x86_64", "amd64"):
    LEVELS = {"avx512": ["-march=x86-64-v4", "-mtune=generic"], "avx2": ["-march=x86-64-v3", "-mtune=generic"],
              "baseline": ["-march=x86-64", "-mtune=generic"]}
else:
    LEVELS = {"baseline": []}
setup(ext_modules=[Pybind11Extension(f"prune_eval._fastcheck_{level}", sources=["prune_eval/_fastcheck.cpp"],
                                     cxx_std=17, extra_compile_args=FLAGS + flags,
                                     define_macros=[("FASTCHECK_MODULE", f"_fastcheck_{level}")])
                   for level, flags in LEVELS.items()])
