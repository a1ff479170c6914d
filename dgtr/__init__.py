"""dgtr-bench's core: hand, objects, grasps, data, DGTR (see the README).

Importing it sets ``MKL_CBWR=AUTO,STRICT`` unless the environment already sets
``MKL_CBWR``: without it Intel MKL (PyTorch's CPU BLAS) picks kernels by the memory
alignment of their inputs, so the same command could give different low bits, and
different grasps, from run to run. It must precede MKL's first call, so import this
package before torch; measurements and limits: ``docs/reproducibility.md``.
"""
import os as _os

_os.environ.setdefault("MKL_CBWR", "AUTO,STRICT")
