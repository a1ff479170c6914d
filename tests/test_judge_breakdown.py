"""`bench perf judge`'s breakdown: every stage measured, per grasp, and the
q1 shortcut for penetrating grasps changes no value."""
import numpy as np
import torch

from dgtr.data.fixture import make_fixture


def test_breakdown_reports_every_stage(tmp_path):
    from bench.perf.judge import STAGES, judge_breakdown

    root = make_fixture(tmp_path / "fx", grasps_per_object=2)
    seen = []
    rows = judge_breakdown(str(root), n=1, progress=lambda name, code, r: seen.append(code))
    r = rows["current"]
    assert list(rows) == ["current"] and r["n"] == len(seen) >= 2
    assert all(r[k] >= 0 for k in STAGES) and r["simulate"] > 0 and r["prepare"] > 0
    assert abs(r["total"] - sum(r[k] for k in STAGES)) < 1e-12


def test_q1_skips_only_what_it_would_zero():
    from dgtr.data.specs import open_dataset
    from dgtr.hand.model import HandModel
    from sim_eval.metrics.q1 import PENETRATION_LIMIT, q1

    ds = open_dataset("mini:test")
    code = ds.codes[0]
    obj, g = ds.load_object(code), ds.grasps(code, dtype=torch.float64)[:6]
    hand = HandModel()
    full = q1(hand, obj, g)
    pen = np.array([0.0, 0.01, 0.0, 0.006, np.nan, 0.001])
    part = q1(hand, obj, g, penetration_m=pen)
    assert (part[pen >= PENETRATION_LIMIT] == 0).all()
    keep = ~(pen >= PENETRATION_LIMIT)
    np.testing.assert_array_equal(part[keep], full[keep])
    assert full[keep].max() > 0


def test_revision_worktree_checks_out_and_cleans_up():
    import subprocess

    import pytest

    from dgtr.provenance import revision_worktree

    if subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True).returncode:
        pytest.skip("not a git checkout")
    with revision_worktree("HEAD") as tree:
        assert (tree / "pyproject.toml").is_file()
    assert not tree.exists()
    with pytest.raises(RuntimeError, match="cannot check it out"):
        with revision_worktree("no-such-revision-xyz"):
            pass


def test_end_to_end_counts_the_workers_cpu(tmp_path):
    """`bench perf`'s end-to-end figure: bench run --methods gt in a fresh interpreter;
    the CPU-seconds include the workers' (the driver alone simulates nothing)."""
    from bench.perf.end_to_end import end_to_end

    root = make_fixture(tmp_path / "fx", grasps_per_object=2)
    seen = []
    out = end_to_end(str(root), n=2, workers=(1,), progress=lambda name, w, r: seen.append((name, w)))
    r = out["current"][1]
    assert seen == [("current", 1)] and r["n"] >= 3
    assert r["cpu"] > 0 and r["wall"] > 0 and 0 <= r["success_all"] <= 100
