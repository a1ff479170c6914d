"""The bundled mini benchmark: what the [data] issue promises of it, checked on the files."""
import csv
import io
import json

import numpy as np
import pytest
import torch

from bench.cli import main
from dgtr.data.specs import open_dataset
from dgtr.data.dexgraspnet import DexGraspNetDataset
from dgtr.data.mini import MINI_ROOT, mini_specs
from dgtr.synthesis.mini import MINI_SETTINGS



@pytest.fixture(scope="module")
def manifest():
    path = MINI_ROOT / "manifest.json"
    assert path.is_file(), f"{path} missing: the bundled benchmark is package data (rebuild: bench build-mini)"
    return json.loads(path.read_text())


def test_splits_sizes_and_sources(manifest):
    splits = manifest["splits"]
    train, test = set(splits["train"]), set(splits["test"])
    assert len(train) >= 60 and len(test) >= 20 and not train & test
    by_code = {o["code"]: o for o in manifest["objects"]}
    real = [c for c in test if by_code[c]["source"].startswith("pybullet_data:")]
    assert len(real) >= 5
    assert all("zlib" in by_code[c]["license"] for c in real)
    assert all(by_code[c]["n_validated"] >= 32 for c in train)
    assert manifest["settings_digest"] == MINI_SETTINGS.digest()  # built with the settings in the code
    assert {o["code"] for o in manifest["objects"]} | {o["code"] for o in manifest["skipped"]} == \
        {code for code, _, _ in mini_specs()}


def test_records_match_manifest_and_passed_the_judge(manifest):
    ds = DexGraspNetDataset(MINI_ROOT)
    for o in manifest["objects"]:
        recs = ds.records(o["code"])
        assert len(recs) == o["n_validated"]
        assert all(all(r["held"]) for r in recs)
        assert max(r["penetration_m"] for r in recs) <= 0.005  # the dexgraspnet protocol's gate
        assert {round(float(r["scale"]), 6) for r in recs} == {o["scale"]}


def test_shipped_grasps_are_inside_the_joint_limits(manifest, capsys):
    """Issue 23: every stored grasp (test, train and the bigger split) is a pose the MJCF
    hand can take, so ``bench inspect`` finds no joint problem in the bundled data."""
    from dgtr.data.mini import FULL_ROOT

    for root in (MINI_ROOT, FULL_ROOT):
        ds = DexGraspNetDataset(root)
        for code in ds.codes:
            assert ds.grasps(code, dtype=torch.float64).joint_violation().max().item() == 0.0, code
    assert main(["inspect", "mini", "--split", "test"]) == 0
    assert "outside the MJCF limits" not in capsys.readouterr().out


def test_size_budget(manifest):
    total = sum(p.stat().st_size for p in MINI_ROOT.rglob("*") if p.is_file())
    assert total <= 15 * 2 ** 20


def test_bench_inspect_mini_splits(capsys, manifest):
    assert main(["inspect", "mini", "--split", "test", "--csv"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert {r["object"] for r in rows} == set(manifest["splits"]["test"])
    assert all(int(r["n_grasps"]) >= 1 for r in rows)
    assert main(["inspect", "mini", "--split", "nope"]) == 1
    assert "unknown split 'nope'" in capsys.readouterr().err


def test_grasps_rejudged_hold(hand64, manifest):
    """A few shipped grasps, re-judged now, still hold (the judge is deterministic here;
    one marginal flip is tolerated across platforms)."""
    from sim_eval.physics.hold import JudgeHands, six_direction_test

    ds = open_dataset("mini:test")
    real = next(c for c in ds.codes if c.startswith("pybullet-"))
    held = []
    for code in (ds.codes[0], real):
        g = ds.grasps(code, dtype=torch.float64)[torch.arange(3)]
        held += six_direction_test(ds.load_object(code), g, protocol="dexgraspnet", hands=JudgeHands(hand64)).success_all.tolist()
    assert sum(held) >= len(held) - 1


def test_torch_dataset_on_mini(manifest):
    from dgtr.data.torch_dataset import GraspSetDataset

    tds = GraspSetDataset("mini:train", n_points=4096)
    assert len(tds) == len(manifest["splits"]["train"])
    item = tds[0]
    assert item["points"].shape == (4096, 3) and item["joints"].shape[1] == 22
    assert len(item["translation"]) >= 32 and np.isfinite(item["points"].numpy()).all()


def test_gate_and_pen_agree_on_every_shipped_test_grasp(hand64):
    """One kernel, one point set: the hold test's start-penetration gate passes a grasp
    exactly when its Pen (computed standalone) is under 5 mm and the hand's own points
    are no deeper than that inside the object (the gate's other side)."""
    import dataclasses

    from sim_eval.metrics.penetration import NON_PENETRATION_CM, penetration_cm
    from sim_eval.physics.hold import JudgeHands, prepare_grasps
    from sim_eval.physics.protocol import get_protocol

    # the gate runs before the closing; the ramp closing skips the squeeze's search (speed)
    proto = dataclasses.replace(get_protocol("dexgraspnet"), closing="pregrasp_squeeze")
    assert proto.penetration_gate * 100 == NON_PENETRATION_CM
    ds = open_dataset("mini:test")
    hands = JudgeHands(hand64)
    n = gated = 0
    for code in ds.codes:
        obj, g = ds.load_object(code), ds.grasps(code, dtype=torch.float64)
        prep = prepare_grasps(obj, g, protocol=proto, hands=hands)
        pen = penetration_cm(hand64, obj, g)
        passed = prep.reason != "penetration"
        expected = (pen < NON_PENETRATION_CM) & (prep.hand_depth_m <= proto.penetration_gate)
        assert (passed == expected).all(), (code, pen[passed != expected])
        np.testing.assert_allclose(np.maximum(prep.penetration_m, 0) * 100, pen, rtol=0, atol=1e-12)
        n, gated = n + len(g), gated + int((~passed).sum())
    # a few shipped grasps are deeper than 5 mm: 10 as built, 24 since their joints were
    # clamped into the limits (issue 23; one of them by its hand depth alone)
    assert n == 941 and 0 < gated < 30


#: sha256 over the test split's 20 grasp files and meshes (code, NUL, bytes; codes sorted).
#: Changed in issue 23: the stored joints clamped into the MJCF limits the hand has
#: (``python scripts/clamp_bundled_grasps.py``: 225 of the 941 grasps moved, every
#: object, count, order and other value kept; re-judged in results/README.md). Built at
#: 5f6eeca, it was eeebab4c253885d47d4f30cc27d4ddccc7961645bda90755b902dfea7846cae9,
#: the files of every table in results/ made before that change.
TEST_SPLIT_SHA256 = "72084496e698be996dbf204ad79e2945aaa52eadc26fc9dac4808bdad9777977"


def test_test_split_is_bit_for_bit_unchanged(manifest):
    import hashlib

    h = hashlib.sha256()
    for code in sorted(manifest["splits"]["test"]):
        for p in (MINI_ROOT / "dataset" / f"{code}.npy", MINI_ROOT / "meshdata" / code / "coacd" / "decomposed.obj"):
            h.update(code.encode() + b"\0" + p.read_bytes())
    assert len(manifest["splits"]["test"]) == 20
    assert sum(o["n_validated"] for o in manifest["objects"] if o["split"] == "test") == 941
    assert h.hexdigest() == TEST_SPLIT_SHA256
