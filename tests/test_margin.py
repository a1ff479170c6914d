"""The stability margin (sim_eval/physics/margin.py) and the ROC AUC (sim_eval/metrics/auc.py).

The search is checked against known thresholds (a fake probe); the physics on real
DexGraspNet grasps (skipped without ../shared): the margin is ordered (held at half of
it, dropped above 1.5 x it + tol, each an independent hold test at that load), agrees with
the hold test at k = 1, is above 1 for real grasps and about 0 for the palm moved 5 cm
away; ``bench run --margin`` fills the columns, and without it they exist and are empty.
"""
import csv
import dataclasses
import itertools

import numpy as np
import pytest
import torch

from bench.cli import main
from bench.controls import palm_offset
from bench.summary import JUDGE_COLUMNS, SUMMARY_COLUMNS
from dgtr.data.fixture import make_fixture
from sim_eval.metrics.auc import average_ranks, roc_auc
from sim_eval.physics.hold import JudgeHands, SceneCache, resolve_margin, six_direction_test
from sim_eval.physics.margin import MarginSearch
from sim_eval.physics.protocol import DIRECTION_NAMES, get_protocol

PLATE = "mujoco-Ecoforms_Plant_Plate_S11Turquoise"
MUG = "core-mug-8570d9a8d24cb0acbebd3c0c0c70fb03"
#: of the plate's grasps subsampled to 8: margins from 0 to 64 g, 3 of them below 1 in some direction
PLATE_GRASPS = [3, 5, 6]


# --- ROC AUC ----------------------------------------------------------------------------

def _auc_by_pairs(s, y):
    """The slow, obvious AUC: every (positive, negative) pair, a tie counting 1/2."""
    pos, neg = s[y], s[~y]
    return np.mean([1.0 if p > n else 0.5 if p == n else 0.0 for p, n in itertools.product(pos, neg)])


def test_auc_hand_made_cases():
    y = np.array([0, 0, 1, 1, 1], bool)
    assert roc_auc([0.1, 0.2, 0.3, 0.4, 0.5], y) == 1.0  # perfect
    assert roc_auc([0.5, 0.4, 0.3, 0.2, 0.1], y) == 0.0  # inverted
    assert roc_auc([0.3] * 5, y) == 0.5  # all tied
    assert roc_auc([0.1, 0.3, 0.3, 0.4, 0.5], y) == pytest.approx(5.5 / 6)  # one tie across classes
    assert np.isnan(roc_auc([0.1, 0.2], [True, True])) and np.isnan(roc_auc([], []))  # one class absent
    assert roc_auc([np.nan, 0.1, 0.9], [1, 0, 1]) == 1.0  # the non-finite score is left out
    rng = np.random.default_rng(0)
    for _ in range(20):
        s = rng.integers(0, 6, 40).astype(float)  # many ties
        lab = rng.random(40) < 0.4
        assert roc_auc(s, lab) == pytest.approx(_auc_by_pairs(s, lab))
    assert average_ranks([3.0, 1.0, 3.0, 2.0]).tolist() == [3.5, 1.0, 3.5, 2.0]
    with pytest.raises(ValueError, match="labels"):
        roc_auc([0.1, 0.2], [0, 2])
    with pytest.raises(ValueError, match="same length"):
        roc_auc([0.1, 0.2], [0])


# --- the search -------------------------------------------------------------------------

@pytest.mark.parametrize("threshold", [0.0, 0.04, 0.37, 0.99, 1.0, 1.02, 2.0, 7.3, 40.0, 63.9, 64.0, 500.0])
def test_search_brackets_a_known_threshold(threshold):
    s = MarginSearch()
    calls = []

    def probe(k):  # held up to the threshold
        calls.append(k)
        return k <= threshold

    m = s.search(probe, held_at_1=1.0 <= threshold)
    assert len(calls) <= s.max_probes == 7
    if threshold >= s.k_max:
        assert m == s.k_max and calls == [s.k_max]  # censored, one probe
        return
    assert m <= threshold  # a load seen to hold (or 0 / 1)
    if threshold >= 1:
        assert m >= 1 and threshold <= m * (1 + s.tol)
    else:
        assert threshold - m <= s.tol
    assert 1.0 not in calls  # the hold test's own verdict is reused, never re-run


def test_search_settings_are_checked():
    with pytest.raises(ValueError, match="k_max"):
        MarginSearch(k_max=0.5)
    with pytest.raises(ValueError, match="tol"):
        MarginSearch(tol=0.0)
    with pytest.raises(TypeError, match="margin"):
        resolve_margin("yes")
    assert resolve_margin(True) == MarginSearch() and resolve_margin(False) is None


# --- the physics on real grasps (shared DexGraspNet sample) ------------------------------

@pytest.fixture(scope="module")
def plate(shared_sample):
    from dgtr.data.dexgraspnet import DexGraspNetDataset

    ds = DexGraspNetDataset(shared_sample)
    obj = ds.load_object(PLATE)
    g = ds.grasps(PLATE, dtype=torch.float64).subsample(8)[torch.tensor(PLATE_GRASPS)]
    hands, scenes = JudgeHands(), SceneCache()
    result = six_direction_test(obj, g, hands=hands, scenes=scenes, margin=True)
    return obj, g, result, hands, scenes


@pytest.mark.shared
def test_margin_agrees_with_the_hold_test_and_real_grasps_exceed_1(plate):
    obj, g, r, hands, scenes = plate
    plain = six_direction_test(obj, g, hands=hands, scenes=scenes)
    assert (plain.held == r.held).all() and (plain.reason == r.reason).all()  # the margin changes no verdict
    assert ((r.margin_g >= 1) == r.held).all()  # k = 1 is the hold test
    assert r.held.any() and (~r.held).any()  # both kinds are checked
    assert np.isfinite(r.margin_g).all() and (r.margin_g <= 64).all()
    assert np.median(r.margin_g.min(1)) > 1 and (r.margin_g.max(1) > 1).all()


@pytest.mark.shared
def test_margin_where_nothing_was_loaded(plate):
    # invalid input: never simulated, "not held at any load" -> 0; out of budget: not judged -> NaN
    obj, g, r, hands, scenes = plate
    bad = dataclasses.replace(g[:2], joints=g.joints[:2].clone())
    bad.joints[0, 3] = float("nan")
    out = six_direction_test(obj, bad, hands=hands, scenes=scenes, margin=True)
    assert out.reason[0, 0] == "invalid_input" and (out.margin_g[0] == 0).all()
    assert (out.margin_g[1] == r.margin_g[1]).all()  # the valid one beside it: unchanged
    rushed = get_protocol("dexgraspnet", max_seconds_per_grasp=1e-9)
    out = six_direction_test(obj, g[:1], protocol=rushed, hands=hands, scenes=scenes, margin=True)
    assert out.reason[0, 0] == "budget" and np.isnan(out.margin_g).all()


@pytest.mark.shared
def test_margin_is_ordered(plate):
    # each check is an independent hold test with the load scaled (protocol load_per_kg),
    # settle included: held at half the margin, dropped above the bracket's top
    obj, g, r, hands, scenes = plate
    tol = MarginSearch().tol
    checked = 0
    for b, i in zip(*np.nonzero((r.margin_g > 0.1) & (r.margin_g < 6.5))):  # load_per_kg <= 100 N/kg
        m = r.margin_g[b, i]
        for k, want in ((m / 2, True), (1.5 * m + tol, False)):
            p = get_protocol("dexgraspnet", load_per_kg=9.8 * k)
            got = six_direction_test(obj, g[b:b + 1], protocol=p, hands=hands, scenes=scenes).held[0, i]
            assert got == want, f"grasp {b} {DIRECTION_NAMES[i]}: margin {m:.2f}, at {k:.2f} g held={got}"
            checked += 1
    assert checked >= 12


@pytest.mark.shared
def test_palm_offset_control_has_no_margin(shared_sample):
    from dgtr.data.dexgraspnet import DexGraspNetDataset

    ds = DexGraspNetDataset(shared_sample)
    obj = ds.load_object(MUG)
    g = ds.grasps(MUG, dtype=torch.float64).subsample(8)
    r = six_direction_test(obj, palm_offset(g), margin=True)
    low = r.margin_g.min(1)  # (8,)
    assert np.median(low) == 0.0 and low.mean() < 0.25, low


# --- bench run --------------------------------------------------------------------------

def _rows(path):
    return list(csv.DictReader(path.open()))


@pytest.mark.shared
def test_bench_run_margin_fills_the_columns(shared_sample, tmp_path):
    out = tmp_path / "m"
    assert main(["run", "--dataset", f"dexgraspnet:{shared_sample}", "--methods", "gt,control:palm-offset",
                 "--objects", MUG, "--grasps-per-object", "1", "--workers", "1", "--timing-objects", "0",
                 "--margin", "--out", str(out)]) == 0
    grasps = _rows(out / "grasps.csv")
    assert len(grasps) == 10  # 5 scales x 1 grasp x 2 methods
    for row in grasps:
        per_dir = [float(row[f"margin_g_{d}"]) for d in DIRECTION_NAMES]
        assert float(row["margin_g"]) == pytest.approx(min(per_dir), abs=1e-4)
        assert all((m >= 1) == bool(int(row[f"held_{d}"])) for m, d in zip(per_dir, DIRECTION_NAMES))
    summary = {r["method"]: r for r in _rows(out / "summary.csv")}
    assert list(next(iter(summary.values()))) == SUMMARY_COLUMNS
    gt = [float(r["margin_g"]) for r in grasps if r["method"] == "gt"]
    assert float(summary["gt"]["margin_g_median"]) == pytest.approx(np.median(gt), abs=1e-4) and np.median(gt) > 1
    assert float(summary["control-palm-offset"]["margin_g_median"]) == 0.0
    held = [int(r["success_all"]) for r in grasps]
    q1 = [float(r["q1"]) for r in grasps]
    for method, rows in summary.items():
        mine = [i for i, r in enumerate(grasps) if r["method"] == method]
        want = roc_auc(np.array(q1)[mine], np.array(held)[mine].astype(bool))
        assert (rows["q1_auc"] == "" and np.isnan(want)) or float(rows["q1_auc"]) == pytest.approx(want, abs=1e-4)
    # both methods together: both classes present, and the margin separates them by construction
    assert roc_auc([float(r["margin_g"]) for r in grasps], np.array(held, bool)) == 1.0


def test_bench_run_without_margin_has_empty_columns(tmp_path):
    root = make_fixture(tmp_path / "fx", grasps_per_object=2)
    out = tmp_path / "plain"
    assert main(["run", "--dataset", f"dexgraspnet:{root}", "--methods", "gt", "--max-objects", "1",
                 "--grasps-per-object", "1", "--workers", "1", "--timing-objects", "0", "--out", str(out),
                 "--set", "hold_time=0.2"]) == 0
    grasps = _rows(out / "grasps.csv")
    assert grasps and all(g["margin_g"] == "" and all(g[f"margin_g_{d}"] == "" for d in DIRECTION_NAMES)
                          for g in grasps)
    summary = _rows(out / "summary.csv")
    assert list(summary[0]) == SUMMARY_COLUMNS and set(JUDGE_COLUMNS) <= set(summary[0])
    assert summary[0]["margin_g_median"] == "" and summary[0]["margin_auc"] == ""
