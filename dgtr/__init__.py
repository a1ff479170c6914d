"""dgtr-bench's core: hand, objects, grasps, data, DGTR (see the README).

Importing it asks Intel MKL (PyTorch's CPU BLAS) for results that do not depend on
memory alignment, ``MKL_CBWR=AUTO,STRICT`` (MKL's strict conditional numerical
reproducibility on this CPU's fastest code path), unless the environment already sets
``MKL_CBWR``. Without it MKL picks kernels by the alignment of their inputs, so the
same command gave different low bits from run to run whenever anything else in the
process allocated differently -- enough for AB-TTA's optimisation or a judged grasp's
simulation to end elsewhere. Measured on the CI regression run (``scripts/regression.sh``,
3 objects, gt, dgtr, ddg) with two code trees that differ only in what they allocate:

======================  ===========================  ===================================
``MKL_CBWR``            grasp rows that differed      dgtr's predict time (AB-TTA)
======================  ===========================  ===================================
unset                   53 of 192                     35-42 s
``AUTO``                1 of 192                      (not timed alone)
``AUTO,STRICT``         0 of 192                      42 s
``COMPATIBLE``          0 of 192                      48-56 s (the full reference: 2x)
======================  ===========================  ===================================

A fresh clone's CI run (a new venv, this machine) still differed from the reference made
under ``AUTO,STRICT`` in 1 of 192 rows (2 values of one dgtr grasp): far fewer
differences, not none. ``COMPATIBLE`` would also agree across CPU models, but halves MKL's speed on batched
work, so it is not the default; set it yourself for cross-machine comparisons. Other
CPUs, torch or MuJoCo builds and thread counts may still move a grasp. It must be set
before MKL's first call: the ``bench`` command imports this package before torch, and
the judge's worker processes inherit it.
"""
import os as _os

_os.environ.setdefault("MKL_CBWR", "AUTO,STRICT")
