"""``bench perf latency``: inference time of methods at batch 1, the multi-pass table's T_inf.

For each method (``[LABEL=]SPEC`` as in ``bench run``), one observation (the first object
of ``--dataset`` at its first scale, ``--points`` farthest-point samples: 4,096 as in
``bench run``, or the networks' input size so that no reduction is timed), one
:meth:`GraspMethod.predict` call per repeat with a fresh seed each, after ``warmup``
untimed calls; the median and the 10th/90th percentiles of ``repeats`` wall times, on the
threads the caller set (``bench perf`` uses one). Everything a method does inside
``predict`` counts: for DGTR with ``tta=False`` that is the network and the cloud's
farthest-point reduction; for UniDexGrasp every pass (IPDF over its grid, the rotated
cloud's encoding, the flow's sampling).
"""
from __future__ import annotations

import time

import numpy as np

__all__ = ["method_latency"]


def method_latency(dataset: str, methods, *, repeats: int = 20, warmup: int = 2, points: int = 4096) -> list[dict]:
    """``methods``: :class:`~dgtr.learning.registry.MethodSpec` s -> one row per method:
    ``label, median_ms, p10_ms, p90_ms, repeats, n_grasps``. ``points``: the observation's
    cloud size (``bench run``: 4,096; the networks' input size, 1,024 for the CPU
    configuration, times the network without the cloud's farthest-point reduction)."""
    import torch

    from dgtr.learning.registry import build_method
    from bench.evaluate import observations
    from dgtr.data.specs import open_dataset

    ds = open_dataset(dataset)
    code = ds.codes[0]
    obs = observations(code, ds.load_object(code), ds.grasps(code, dtype=torch.float64).scale.numpy(),
                       n_points=points)[:1]
    rows = []
    for spec in methods:
        method = build_method(spec.spec, spec.options, dataset=ds)
        for i in range(warmup):
            method.predict(obs, seed=1000 + i)
        times, n = [], 0
        for i in range(repeats):
            t0 = time.perf_counter()
            out = method.predict(obs, seed=i)
            times.append(time.perf_counter() - t0)
            n = len(out[0])
        ms = 1000 * np.asarray(times)
        rows.append(dict(label=spec.label, median_ms=float(np.median(ms)), p10_ms=float(np.percentile(ms, 10)),
                         p90_ms=float(np.percentile(ms, 90)), repeats=repeats, n_grasps=n, object=code))
    return rows
