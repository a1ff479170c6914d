"""dgtr-bench's core: hand, objects, grasps, data, DGTR (see the README).

Importing it sets ``MKL_CBWR=AUTO,STRICT`` unless the environment already sets
``MKL_CBWR``: without it Intel MKL (PyTorch's CPU BLAS) picks kernels by the memory
alignment of their inputs, so the same command could give different low bits, and
different grasps, from run to run. It must precede MKL's first call, so import this
package before torch; measurements and limits: ``docs/reproducibility.md``.

It also sets ``THP_MEM_ALLOC_ENABLE=1`` unless the environment sets it: PyTorch then asks
for transparent huge pages on its CPU allocations of 2 MB and more. Fresh memory is
touched page by page, and on this project's machines page faults are slow: a DSMT training
step (batch 32, one thread) went from 4.19 to 2.81 CPU-s with it, faulting in the encoder's
and the chamfer's large temporaries less (the values are the same, only where the memory
comes from changes). It must precede torch's first large
allocation. Measured in ``results/README.md``, "Huge pages".
"""
import os as _os

_os.environ.setdefault("MKL_CBWR", "AUTO,STRICT")
_os.environ.setdefault("THP_MEM_ALLOC_ENABLE", "1")
