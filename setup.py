"""The compiled collision checker: everything else is in pyproject.toml."""

from setuptools import Extension, setup

# Built for this machine's CPU: the checker runs eight configurations per SIMD register, so
# AVX-512 (or AVX2) matters; -fno-math-errno lets square roots vectorize.
setup(ext_modules=[Extension("prune_eval._fastcheck", sources=["prune_eval/_fastcheck.cpp"], language="c++",
                             extra_compile_args=["-O3", "-std=c++17", "-march=native", "-fno-math-errno",
                                                 "-ffp-contract=fast"])])
