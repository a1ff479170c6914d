"""Shared fixtures. Tests that need the real DexGraspNet sample skip when it is absent."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch

from bench.render.backends import prefer_headless_gl

# MuJoCo picks its OpenGL backend when first imported: headless EGL (where no display is
# set and MUJOCO_GL is not), so that the renderer's MuJoCo tests run in the whole suite too.
prefer_headless_gl()

# One intra-op thread: the suite is many small tensor ops, where OpenMP threads only add
# barrier waits, and on a shared 2-core machine they make it 10x slower.
torch.set_num_threads(1)

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "dexgraspnet_sample"


def pytest_addoption(parser):
    parser.addoption("--fuzz-cases", type=int, default=None,
                     help="mutants for tests/test_safe_pickle.py's fuzz test (default 500; or DGTR_FUZZ_CASES)")


@pytest.fixture(scope="session")
def shared_sample() -> Path:
    if not (SHARED / "dataset").is_dir():
        pytest.skip(f"real DexGraspNet sample not found at {SHARED}")
    return SHARED


@pytest.fixture(scope="session")
def hand64():
    from dgtr.hand.model import HandModel

    return HandModel(dtype=torch.float64)


@pytest.fixture(scope="session")
def judge_hands(hand64):
    """The judge's hands (``JudgeHands``) around :func:`hand64`."""
    from sim_eval.physics.hold import JudgeHands

    return JudgeHands(hand64)


@pytest.fixture(scope="session")
def box6():
    """A 6 cm cube as an ``ObjectModel`` (float64)."""
    import trimesh

    from dgtr.objects.model import ObjectModel

    return ObjectModel([trimesh.creation.box(extents=(0.06, 0.06, 0.06))], name="box", dtype=torch.float64)


@pytest.fixture(scope="session")
def hand32():
    from dgtr.hand.model import HandModel

    return HandModel(dtype=torch.float32)


@pytest.fixture(scope="session")
def fixture3(tmp_path_factory) -> Path:
    """The generated 3-primitive DexGraspNet-layout fixture, 3 grasps per object."""
    from dgtr.data.fixture import make_fixture

    return make_fixture(tmp_path_factory.mktemp("fx3"), grasps_per_object=3)


def gt_run(root: Path, out: Path, *extra: str, methods: str = "gt", workers: int = 1) -> Path:
    """``bench run`` of ``methods`` on 2 fixture objects, 2 grasps each, a short hold;
    asserts exit 0 and returns ``out``."""
    from bench.cli import main

    assert main(["run", "--dataset", f"dexgraspnet:{root}", "--methods", methods, "--max-objects", "2",
                 "--grasps-per-object", "2", "--workers", str(workers), "--out", str(out),
                 "--set", "hold_time=0.2", *extra]) == 0
    return out


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Never touch the user's ~/.cache from tests."""
    monkeypatch.setenv("DGTR_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def random_joints(n: int, *, seed: int = 0, dtype=torch.float64) -> torch.Tensor:
    from dgtr.hand.joints import joint_limits

    lo, hi = joint_limits(dtype=dtype)
    g = torch.Generator().manual_seed(seed)
    return lo + torch.rand(n, 22, generator=g, dtype=dtype) * (hi - lo)


def random_rotations(n: int, *, seed: int = 0, dtype=torch.float64) -> torch.Tensor:
    from dgtr.geometry.rotations import quaternion_to_matrix

    g = torch.Generator().manual_seed(seed)
    return quaternion_to_matrix(torch.randn(n, 4, generator=g, dtype=dtype))


def torchrun_train(method: str, config: Path, out: Path, *, ranks: int = 2):
    """``torchrun --nproc_per_node=ranks -m bench train METHOD --config CONFIG --out OUT``
    on the CPU (gloo, loopback, one thread per rank); returns the completed process."""
    import os
    import socket
    import subprocess
    import sys

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    for k in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(k, None)
    return subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nnodes=1", f"--nproc_per_node={ranks}",
                           "--master_addr=127.0.0.1", f"--master_port={port}", "-m", "bench", "train", method,
                           "--config", str(config), "--out", str(out)],
                          capture_output=True, text=True, env=env, timeout=300)


def need(module: str):
    """``pytest.importorskip(module)``, except in CI (``DGTR_CI=1``, set by ``.ci/run``), where a
    missing optional dependency (Ray, pyarrow: the test extras) fails the test instead of
    skipping it, so that CI's log shows the cluster path run."""
    import importlib
    import os

    if os.environ.get("DGTR_CI") == "1":
        return importlib.import_module(module)
    return pytest.importorskip(module)



@pytest.fixture
def headless_browser(tmp_path) -> tuple[str, list[str]]:
    """``(chromium, flags)`` for ``--dump-dom`` / ``--screenshot`` of an offline page;
    skips where no chromium is installed, fails in CI (``.ci/run`` installs Debian's)."""
    import os
    import shutil

    exe = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if exe is None:
        if os.environ.get("DGTR_CI") == "1":
            pytest.fail("no headless browser: .ci/run installs Debian's chromium")
        pytest.skip("no chromium on this machine (apt-get install chromium)")
    return exe, ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 f"--user-data-dir={tmp_path / 'profile'}"]
