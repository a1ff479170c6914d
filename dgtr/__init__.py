"""dgtr-bench's core: hand, objects, grasps, data, DGTR (see the README).

Importing it asks Intel MKL (PyTorch's CPU BLAS) for bitwise-reproducible results,
``MKL_CBWR=COMPATIBLE``, unless the environment already sets ``MKL_CBWR``. Without it
MKL picks kernels by the memory alignment of their inputs, so the same command gave
different low bits from run to run whenever anything else in the process allocated
differently -- enough for AB-TTA's optimisation or a judged grasp's simulation to end
elsewhere (measured on the CI regression run, ``scripts/regression.sh``: two code trees
that differ only in what they allocate gave different values in 53 of 192 grasp rows;
with ``MKL_CBWR=COMPATIBLE`` every value was equal; ``MKL_CBWR=AUTO`` left 1 row
different). It costs about 10% on DGTR's AB-TTA (``bench perf latency --methods dgtr``,
5 repeats: 27.8 s vs 24.6 s per object) and nothing measurable in the judge, whose time
is MuJoCo's and qhull's. It must be set before MKL's first call: the ``bench`` command
imports this package before torch, and the judge's worker processes inherit it. Set
``MKL_CBWR=AUTO`` (or ``OFF``) yourself to trade that for speed.
"""
import os as _os

_os.environ.setdefault("MKL_CBWR", "COMPATIBLE")
