"""`bench diagnose`: the figures separate a method that sees the object (the ground truth)
from one that does not (the same palms for every object), and the command reports them."""
from __future__ import annotations

import json

import pytest
import torch

from bench.diagnose import (blind_palms, gt_subsets, load_cases, palm_ratio, query_spread, reference_sets, swap_test,
                            train_eval_gap)
from dgtr.data.specs import open_dataset
from dgtr.grasp import GraspBatch


@pytest.fixture(scope="module")
def cases():
    ds = open_dataset("mini:test")
    return load_cases(ds, ds.codes[:4])


def _at(g: GraspBatch, s: float) -> GraspBatch:
    return GraspBatch(g.translation, g.rotation, g.joints, torch.full_like(g.scale, s))


def test_the_ground_truth_sees_the_object_and_a_blind_predictor_does_not(cases):
    gt, idx = gt_subsets(cases, 8)
    blind = blind_palms(open_dataset("mini:train"), 8)
    blinds = [_at(blind, c.observation.scale) for c in cases]
    # swap test: the ground truth penetrates the object it is moved to, not its own
    s_gt, s_blind = swap_test(gt, cases), swap_test(blinds, cases)
    assert s_gt["own"]["eta_np"] >= s_gt["swapped"]["eta_np"] + 30, s_gt
    # the same palms everywhere: moving them to the next object changes nothing in the mean
    assert s_blind["own"] == pytest.approx(s_blind["swapped"]), s_blind
    # palm ratio: below the blind predictor's for the ground truth's own subset
    refs = reference_sets(cases, idx)
    assert palm_ratio(gt, refs)["ratio"] < palm_ratio(blinds, refs)["ratio"] - 0.1
    # query spread: a blind predictor's queries do not move across objects
    assert query_spread(blinds)["across_cm"] == pytest.approx(0.0, abs=1e-9)
    assert query_spread(blinds)["within_cm"] > 1.0
    assert query_spread([gt[0], gt[1][:3]]) is None  # no fixed query order


def test_train_eval_gap_sees_dropout_and_batch_statistics():
    torch.manual_seed(0)
    x = torch.randn(4, 16, 3)

    class Toy(torch.nn.Module):
        def __init__(self, p: float):
            super().__init__()
            self.lin, self.drop = torch.nn.Linear(3, 3), torch.nn.Dropout(p)

        def forward(self, pts):
            t = self.drop(self.lin(pts.mean(1)))
            return dict(translation=t[:, None], rotation=torch.eye(3).expand(len(pts), 1, 3, 3))

    assert train_eval_gap(Toy(0.0), x)["palm_cm"] == pytest.approx(0.0, abs=1e-9)
    m = Toy(0.5).eval()
    assert train_eval_gap(m, x)["palm_cm"] > 0 and not m.training  # the mode is restored
    assert train_eval_gap(torch.nn.Linear(3, 3), x) is None


def test_bench_diagnose_reports_every_figure(tmp_path, capsys):
    from bench.cli import main

    out = tmp_path / "d.json"
    assert main(["diagnose", "dgtr", "--objects", "3", "--grasps", "4", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "palm ratio" in text and "swap: eta_np" in text and "train/eval gap" in text
    r = json.loads(out.read_text())
    assert r["options"] == {"tta": "False"} and r["n_objects"] == 3 and r["n_grasps"] == [16, 16, 16]
    for row in ("method", "gt", "blind"):
        assert 0 < r["palm_ratio"][row]["ratio"] < 2
        assert set(r["swap_test"][row]) == {"own", "swapped"}
    assert r["query_spread"]["method"]["within_cm"] > 0 and r["train_eval_gap"]["method"]["palm_cm"] >= 0
    assert main(["diagnose", "dgtr", "--objects", "proc-bowl-100"]) == 2  # one object: nothing to compare
