"""DGTR model benchmarks (pytest-benchmark). In the test suite they run once, untimed
(``--benchmark-disable``) on a batch of one; measure (batch 32, 2 threads) with::

    python -m pytest tests/benchmarks/test_perf_dgtr.py --benchmark-enable \\
        --benchmark-columns=min,median,iqr,rounds --benchmark-group-by=group

or, on a machine shared with other work, every cell in turn (the table of
:mod:`dgtr.learning.pointnet2`)::

    python tests/benchmarks/test_perf_dgtr.py 5     # 5 rounds

and both again with glibc keeping freed memory (the large activations then skip ``mmap``
and its page faults)::

    MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=100000000000 MALLOC_TOP_PAD_=1000000000 python ...

Settings: ``a`` the paper's (4,096 points, centroids 1024/512/128), ``b`` 2,048 points with
512/256/128, ``c`` 1,024 with 256/128/64 (k 32/16/8 throughout). ``fwd``: eval forward
under ``no_grad``; ``step``: train-mode forward + backward + Adam step on a dummy loss;
``idx``: precomputed grouping indices, ``grouping``: FPS/kNN in every call.
"""
from __future__ import annotations

import contextlib
import os
import statistics
import sys
import time

import pytest
import torch

import dgtr.learning.pointnet2 as pointnet2
from dgtr.model.dgtr import DGTRConfig, build_dgtr

SETTINGS = {"a": (4096, (1024, 512, 128)), "b": (2048, (512, 256, 128)), "c": (1024, (256, 128, 64))}
BATCH = 32


@pytest.fixture(autouse=True)
def _two_threads(request):
    """Timed runs use both cores; the untimed suite run keeps the suite's one thread."""
    if request.config.getoption("benchmark_disable", default=True):
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def _model(setting: str = "a", *, seed: int = 0, **overrides):
    n_points, centroids = SETTINGS[setting]
    torch.manual_seed(seed)
    return build_dgtr(DGTRConfig(n_points=n_points, sa_centroids=centroids, **overrides))


def _cloud(B: int, P: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    return (torch.rand(B, P, 3, generator=g) - 0.5) * 0.2


def _dummy_loss(out) -> torch.Tensor:
    return sum(layer[k].float().square().mean() for layer in [out] + out["aux_outputs"]
               for k in ("translation", "rotation", "joints"))


def _train_step(model, points, indices=None, *, autocast: bool = False, forward=None):
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    forward = forward or model
    ctx = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if autocast else contextlib.nullcontext

    def step():
        with ctx():
            loss = _dummy_loss(forward(points, indices))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return loss

    return step


def _pedantic(benchmark, fn, seconds_per_call: float):
    rounds = 3 if seconds_per_call > 1 else 5
    return benchmark.pedantic(fn, rounds=rounds, iterations=1, warmup_rounds=1)


# ---------------------------------------------------------------- the two headline numbers

@pytest.mark.benchmark(group="dgtr")
def test_forward_16_grasps_paper_config(benchmark):
    """Inference: one cloud of 4,096 points -> 16 grasps (FPS/kNN included)."""
    model = _model("a").eval()
    pts = _cloud(1, 4096)

    def run():
        with torch.no_grad():
            return model(pts)

    out = _pedantic(benchmark, run, 0.2)
    assert out["translation"].shape == (1, 16, 3)


@pytest.mark.benchmark(group="dgtr")
def test_train_step_batch8_paper_config(benchmark):
    """Forward + backward + Adam step, batch 8 (2 in the untimed suite run), FPS/kNN included."""
    B = 2 if benchmark.disabled else 8
    model = _model("a").train()
    loss = _pedantic(benchmark, _train_step(model, _cloud(B, 4096)), 2)
    assert torch.isfinite(loss)


# ---------------------------------------------------------------- the settings table

def _torch_gather(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """The textbook gather: ``torch.gather`` with the index expanded over the channels."""
    B, _, C = values.shape
    flat = idx.reshape(B, -1, 1).expand(-1, -1, C)  # (B, n * k, C)
    return torch.gather(values, 1, flat).reshape(idx.shape + (C,))


#: one change each against the fp32 training step with precomputed indices (``fp32``
#: itself again, measured next to them)
VARIANTS = ["fp32", "torch-gather", "gather-then-project", "no-batchnorm", "bf16-autocast", "bf16-no-batchnorm",
            "compile-encoder", "compile-encoder-bf16"]


def make_cell(setting: str, mode: str, grouping: str, variant: str = "fp32", *, batch: int = BATCH):
    """A zero-argument callable running one measurement of the table, its set-up done
    (and, for ``compile-*``, its compilation). ``mode``: ``fwd`` or ``step``; ``grouping``:
    ``idx`` (precomputed) or ``grouping``."""
    model = _model(setting, sa_batch_norm="no-batchnorm" not in variant)
    if variant == "gather-then-project":
        for layer in model.encoder.layers:
            layer.project_before_gather = False
    if "compile" in variant:
        model.encoder = torch.compile(model.encoder)
    pts = _cloud(batch, SETTINGS[setting][0])
    indices = model.grouping_indices(pts) if grouping == "idx" else None
    if mode == "fwd":
        model.eval()

        def run():
            with torch.no_grad():
                return model(pts, indices)["translation"]
    else:
        run = _train_step(model.train(), pts, indices, autocast="bf16" in variant)
    if variant == "torch-gather":
        inner = run

        def run():
            saved, pointnet2.gather_points = pointnet2.gather_points, _torch_gather
            try:
                return inner()
            finally:
                pointnet2.gather_points = saved
    if "compile" in variant:
        run()  # compile outside the timing
    return run


@pytest.mark.parametrize("grouping", ["idx", "grouping"])
@pytest.mark.parametrize("mode", ["fwd", "step"])
@pytest.mark.parametrize("setting", ["a", "b", "c"])
@pytest.mark.benchmark(group="dgtr-settings")
def test_setting(benchmark, setting, mode, grouping):
    run = make_cell(setting, mode, grouping, batch=1 if benchmark.disabled else BATCH)
    out = _pedantic(benchmark, run, {"a": 3, "b": 1.5, "c": 0.8}[setting])
    assert torch.isfinite(out).all()


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("setting", ["a", "c"])
@pytest.mark.benchmark(group="dgtr-speedups")
def test_speedup(benchmark, setting, variant):
    """Training steps with precomputed indices, one change each against ``fp32``."""
    if "compile" in variant and benchmark.disabled:
        pytest.skip("torch.compile takes 0.5-2 minutes: only with --benchmark-enable")
    run = make_cell(setting, "step", "idx", variant, batch=1 if benchmark.disabled else BATCH)
    loss = _pedantic(benchmark, run, 3 if setting == "a" else 0.8)
    assert torch.isfinite(loss)


# ---------------------------------------------------------------- round robin (the docstring table)

def round_robin(rounds: int = 5, *, settings=("a", "b", "c"), speedups=("a", "c"),
                batch: int = BATCH) -> list[tuple[str, float, float, float]]:
    """Every cell once per round, in turn, ``rounds`` times: on a machine shared with
    other work, load bursts then hit every cell alike. Returns ``(cell, min wall s,
    median wall s, min process CPU s)`` (CPU seconds, all threads, are less sensitive to
    other processes taking the cores)."""
    cells = {f"{s}-{m}-{g}": (s, m, g, "fp32") for s in settings for m in ("fwd", "step") for g in ("idx", "grouping")}
    cells.update({f"{s}-step-idx-{v}": (s, "step", "idx", v) for s in speedups for v in VARIANTS})
    runs = {name: make_cell(*spec, batch=batch) for name, spec in cells.items()}
    wall: dict[str, list[float]] = {name: [] for name in runs}
    cpu: dict[str, list[float]] = {name: [] for name in runs}
    for name, run in runs.items():  # warm-up round
        run()
    for _ in range(rounds):
        for name, run in runs.items():
            t, c = time.perf_counter(), time.process_time()
            run()
            wall[name].append(time.perf_counter() - t)
            cpu[name].append(time.process_time() - c)
    return [(name, min(wall[name]), statistics.median(wall[name]), min(cpu[name])) for name in runs]


if __name__ == "__main__":  # python tests/benchmarks/test_perf_dgtr.py [rounds [settings, e.g. ac]]
    import resource

    torch.set_num_threads(2)
    n_rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    chosen = tuple(sys.argv[2]) if len(sys.argv) > 2 else ("a", "b", "c")
    print(f"batch {BATCH}, {torch.get_num_threads()} threads, torch {torch.__version__}, {n_rounds} rounds, "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"{'cell':34s} {'min s':>8s} {'median s':>9s} {'cpu s':>8s} {'1/min /s':>9s}")
    for name, lo, med, cpu_s in round_robin(n_rounds, settings=chosen, speedups=tuple(c for c in chosen if c in "ac")):
        print(f"{name:34s} {lo:8.3f} {med:9.3f} {cpu_s:8.3f} {1 / lo:9.2f}", flush=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(f"load average at the end {os.getloadavg()[0]:.1f}; peak resident memory {peak:.1f} GiB")
