"""One DSMT training step (forward, the stage's losses, backward) on ``mini:train`` clouds in
the shipped configuration (``dgtr/model/configs/mini_full_cpu.toml``), before and after
the training-step speed-ups of issue 23, side by side:

- ``before``: FPS/kNN grouping in every forward pass, and the chamfer's nearest
  neighbours by two distance matrices (one per direction);
- ``after``: the grouping cached per training item (:meth:`DSMT.grouping`) and one
  distance matrix for both directions (:func:`dgtr.model.criterion._nearest`).

In the suite (``--benchmark-disable``) each cell runs once at batch 2 and the two
variants' losses must agree to float tolerance. Measured (batch 32, 2 threads) with::

    python -m pytest tests/benchmarks/test_perf_dsmt_step.py --benchmark-enable \\
        --benchmark-columns=min,median,rounds --benchmark-group-by=group

or every cell in turn on a shared machine (process CPU seconds per step)::

    python tests/benchmarks/test_perf_dsmt_step.py 3

and the step with PyTorch's huge-page allocations off and on (``dgtr/__init__.py`` turns
them on), alternating child processes::

    python tests/benchmarks/test_perf_dsmt_step.py huge-pages 2
"""
from __future__ import annotations

import contextlib
import statistics
import sys
import time
from pathlib import Path

import pytest
import torch

import dgtr.model.criterion as criterion
from dgtr.learning.registry import get_recipe
from dgtr.learning.trainer import Trainer
from dgtr.model.config import TrainConfig

CONFIG = Path(__file__).resolve().parents[2] / "dgtr" / "model" / "configs" / "mini_full_cpu.toml"
BATCH = 32


def _nearest_two_matrices(x, y, *, both=False):
    """The nearest-neighbour pass before issue 23: one distance matrix per direction."""
    xy, yx = [], []
    with torch.no_grad():
        centre = y.mean(1, keepdim=True)
        x, y = x.detach() - centre, y.detach() - centre
        x2, y2 = x.square().sum(-1), y.square().sum(-1)
        for s in criterion._chunks(len(x), x.shape[1] * y.shape[1]):
            xy.append(torch.baddbmm(y2[s, None, :], x[s], y[s].transpose(1, 2), alpha=-2).argmin(2))
            if both:
                yx.append(torch.baddbmm(x2[s, None, :], y[s], x[s].transpose(1, 2), alpha=-2).argmin(2))
    return (torch.cat(xy), torch.cat(yx)) if both else torch.cat(xy)


@contextlib.contextmanager
def _before():
    saved = criterion._nearest
    criterion._nearest = _nearest_two_matrices
    try:
        yield
    finally:
        criterion._nearest = saved


def make_trainer(batch: int, out: Path) -> Trainer:
    # 10 validation objects, so mini:train keeps 50 training items and a batch of 32 is full
    # (the config holds out 30 of mini:train-full's 304)
    cfg = TrainConfig.from_toml(CONFIG).override(["train.dataset=mini:train", f"train.batch_size={batch}",
                                                  "train.val_objects=10", "train.threads=0"])
    return Trainer(get_recipe("dgtr"), cfg, out, progress=False, log=lambda _: None)


def make_cell(tr: Trainer, stage: str, variant: str):
    """A function running one step's forward + losses + backward (no optimiser step: the
    weights stay put, so every call does the same work); returns the loss."""
    recipe, items = tr.recipe, tr.batch_of(0)
    crit = tr.criteria[stage]

    def step():
        tr.model.train()
        torch.manual_seed(0)
        if variant == "before":
            targets = [dict(points=tr.data[i]["points"], translation=tr.data[i]["translation"],
                            rotation=tr.data[i]["rotation"], joints=tr.data[i]["joints"]) for i in items]
            outputs = tr.model(torch.stack([t["points"] for t in targets]))
            with _before():
                loss = crit(outputs, targets)["loss"]
        else:
            outputs, targets = recipe.forward(tr, items, step=None)
            loss = crit(outputs, targets)["loss"]
        tr.model.zero_grad(set_to_none=True)
        loss.backward()
        return loss.detach()

    if variant == "after":
        for i in items:  # the cache is filled once per training run, not per step
            recipe.grouping(tr, i)
    return step


@pytest.fixture(scope="module")
def trainer(tmp_path_factory, request):
    disabled = request.config.getoption("benchmark_disable", default=True)
    return make_trainer(2 if disabled else BATCH, tmp_path_factory.mktemp("dsmt_step"))


@pytest.mark.parametrize("variant", ["before", "after"])
@pytest.mark.parametrize("stage", ["dmt", "smpt"])
@pytest.mark.benchmark(group="dsmt-step")
def test_dsmt_step(benchmark, trainer, stage, variant):
    if not benchmark.disabled:
        torch.set_num_threads(2)
    run = make_cell(trainer, stage, variant)
    loss = benchmark.pedantic(run, rounds=1 if benchmark.disabled else 3, iterations=1, warmup_rounds=0)
    assert torch.isfinite(loss)


def test_before_and_after_give_the_same_loss(trainer):
    a = make_cell(trainer, "smpt", "before")()
    b = make_cell(trainer, "smpt", "after")()
    assert float(b) == pytest.approx(float(a), rel=1e-5)


def round_robin(rounds: int, batch: int = BATCH) -> None:
    import tempfile

    torch.set_num_threads(2)
    tr = make_trainer(batch, Path(tempfile.mkdtemp()))
    cells = {f"{s}-{v}": make_cell(tr, s, v) for s in ("dmt", "smpt") for v in ("before", "after")}
    cpu: dict[str, list[float]] = {k: [] for k in cells}
    wall: dict[str, list[float]] = {k: [] for k in cells}
    for run in cells.values():
        run()  # warm-up
    for _ in range(rounds):
        for name, run in cells.items():
            c, w = time.process_time(), time.perf_counter()
            run()
            cpu[name].append(time.process_time() - c)
            wall[name].append(time.perf_counter() - w)
    print(f"DSMT step, batch {batch}, 2 threads, {rounds} rounds in turn (process CPU s; wall s)")
    for s in ("dmt", "smpt"):
        b, a = min(cpu[f"{s}-before"]), min(cpu[f"{s}-after"])
        print(f"{s:5} before {b:6.2f} CPU-s (wall {statistics.median(wall[f'{s}-before']):5.2f})  "
              f"after {a:6.2f} CPU-s (wall {statistics.median(wall[f'{s}-after']):5.2f})  ratio {b / a:.2f}x")


def _one_process(rounds: int, batch: int = BATCH) -> None:
    """Child of :func:`huge_pages`: the "after" cells' best CPU-s over ``rounds`` steps,
    one thread, printed as ``stage seconds`` lines."""
    import tempfile

    torch.set_num_threads(1)
    tr = make_trainer(batch, Path(tempfile.mkdtemp()))
    for stage in ("dmt", "smpt"):
        run = make_cell(tr, stage, "after")
        run()
        best = float("inf")
        for _ in range(rounds):
            c = time.process_time()
            run()
            best = min(best, time.process_time() - c)
        print(stage, best)


def huge_pages(pairs: int, rounds: int = 3) -> None:
    """The training step with PyTorch's transparent-huge-page allocations off and on
    (``THP_MEM_ALLOC_ENABLE``, read once per process: so one child process per setting,
    alternated ``pairs`` times), one thread, batch 32; the best of each setting."""
    import os
    import subprocess

    best: dict[tuple[str, str], float] = {}
    for _ in range(pairs):
        for thp in ("0", "1"):
            out = subprocess.run([sys.executable, __file__, "child", str(rounds)], check=True, text=True,
                                 capture_output=True, env={**os.environ, "THP_MEM_ALLOC_ENABLE": thp}).stdout
            for line in out.splitlines():
                stage, sec = line.split()
                best[stage, thp] = min(best.get((stage, thp), float("inf")), float(sec))
    print(f"DSMT step, batch {BATCH}, 1 thread, best of {pairs} x {rounds} steps per setting (process CPU s)")
    for stage in ("dmt", "smpt"):
        off, on = best[stage, "0"], best[stage, "1"]
        print(f"{stage:5} huge pages off {off:5.2f}  on {on:5.2f}  ratio {off / on:.2f}x")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "child":
        _one_process(int(sys.argv[2]))
    elif len(sys.argv) > 1 and sys.argv[1] == "huge-pages":
        huge_pages(int(sys.argv[2]) if len(sys.argv) > 2 else 2)
    else:
        round_robin(int(sys.argv[1]) if len(sys.argv) > 1 else 3)
