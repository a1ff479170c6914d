"""End to end: ``bench run --methods gt`` timed in a fresh interpreter (``bench perf``'s figure 3).

:func:`end_to_end` runs ``bench run --methods gt`` on a dataset with at most ``n`` grasps
per (object, scale), metrics included, in a fresh interpreter once per worker count
(1, then 2): wall time and CPU-seconds of the driver and its workers (from
``getrusage``). With ``baseline`` (a git revision, checked out in a temporary worktree)
the same runs alternate with that tree, so both see the same load.
"""
from __future__ import annotations

import contextlib
from pathlib import Path

__all__ = ["end_to_end"]

#: run in a fresh interpreter for each (tree, workers); uses only bench.run.run_benchmark
#: and dgtr.learning.registry.parse_method_specs, so that older revisions (``baseline``) run it too
_E2E_SCRIPT = r"""
import json, resource, sys, tempfile, time
import torch
torch.set_num_threads(1)
from dgtr.learning.registry import parse_method_specs
from bench.run import run_benchmark
root, n, workers = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
def children():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime
with tempfile.TemporaryDirectory() as out:
    w0, c0, k0 = time.perf_counter(), time.process_time(), children()
    rows = run_benchmark(dataset=root, methods=parse_method_specs("gt"), grasps_per_object=n, workers=workers,
                         out=out, progress=False, log=lambda line: None, timing_objects=0)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0 + children() - k0
print(json.dumps(dict(wall=wall, cpu=cpu, n=int(rows[0]["n_grasps"]), success_all=float(rows[0]["success_all"]))))
"""


def end_to_end(root: str, *, n: int = 40, workers: tuple[int, ...] = (1, 2), baseline: str | None = None,
               progress=None) -> dict[str, dict[int, dict]]:
    """``bench run --methods gt`` on ``root`` (``n`` grasps per (object, scale)) once per
    worker count and tree (see the module doc). Returns ``{tree: {workers: {"wall": s,
    "cpu": CPU-s of the driver and its workers, "n": grasps, "success_all": %}}}``."""
    from dgtr.data.specs import absolute_spec
    from dgtr.provenance import revision_worktree, run_in_tree

    spec = absolute_spec(root)
    out: dict[str, dict[int, dict]] = {}
    with contextlib.ExitStack() as stack:
        trees = [("current", Path(__file__).resolve().parents[2])]
        if baseline:
            trees.append((baseline, stack.enter_context(revision_worktree(baseline))))
        for w in workers:
            for name, tree in trees:  # alternating: both trees see the same load
                r = run_in_tree(tree, _E2E_SCRIPT, spec, n, w, what=f"bench run --methods gt ({w} workers)")
                out.setdefault(name, {})[w] = r
                if progress:
                    progress(name, w, r)
    return out
