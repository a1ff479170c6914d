"""The bigger training split ``mini:train-full`` ([data-scale]): its size, its disjointness
from the test split, its package-data budget and its records."""
import json

import pytest
import torch

from dgtr.data.dexgraspnet import DatasetError, DexGraspNetDataset
from dgtr.data.mini import FULL_MIN_VALIDATED, FULL_ROOT, MINI_ROOT, full_specs, mini_specs
from dgtr.data.specs import open_dataset
from dgtr.objects.procedural import EXTRA_KINDS, KINDS
from dgtr.synthesis.mini import FULL_SETTINGS


@pytest.fixture(scope="module")
def full_manifest():
    path = FULL_ROOT / "manifest.json"
    assert path.is_file(), f"{path} missing: the bigger split is package data (build: bench build-mini --full)"
    return json.loads(path.read_text())


def test_specs_never_touch_the_test_split():
    test = [(c, s) for c, s, split in mini_specs() if split == "test"]
    full = full_specs()
    assert len(full) == 248 and len({c for c, _, _ in full}) == 248
    assert not {c for c, _ in test} & {c for c, _, _ in full}
    assert not {s for _, s in test} & {s for _, s, _ in full}
    assert not {c for c, _, _ in mini_specs()} & {c for c, _, _ in full}  # nor the 60 train objects
    seeds = {int(s.rsplit(":", 1)[1]) for _, s, _ in full}
    assert not seeds & {100, 101}
    assert {s.split(":")[1] for _, s, _ in full} == (set(KINDS) - {"bowl", "lshape"}) | set(EXTRA_KINDS)


def test_manifest_matches_the_code(full_manifest):
    assert full_manifest["settings_digest"] == FULL_SETTINGS.digest()
    codes = {o["code"] for o in full_manifest["objects"]} | {o["code"] for o in full_manifest["skipped"]}
    assert codes == {c for c, _, _ in full_specs()}
    assert all(o["n_validated"] >= FULL_MIN_VALIDATED for o in full_manifest["objects"])
    assert set(full_manifest["splits"]) == {"train"}


def test_train_full_is_big_and_disjoint_from_test():
    ds = open_dataset("mini:train-full")
    test = set(open_dataset("mini:test").codes)
    codes = ds.codes
    assert len(codes) >= 300 and not set(codes) & test
    assert set(open_dataset("mini:train").codes) <= set(codes)
    counts = [len(ds.records(c)) for c in codes]
    assert sum(counts) >= 15_000 and min(counts) >= 32
    assert ds.name == "mini:train-full"


def test_records_passed_the_judge(full_manifest):
    ds = DexGraspNetDataset(FULL_ROOT, split="train")
    for o in full_manifest["objects"][::7]:
        recs = ds.records(o["code"])
        assert len(recs) == o["n_validated"]
        assert all(all(r["held"]) for r in recs) and max(r["penetration_m"] for r in recs) <= 0.005
    g = ds.grasps(full_manifest["objects"][0]["code"], dtype=torch.float64)
    assert bool(g.valid_mask().all())
    assert ds.load_object(full_manifest["objects"][0]["code"]).pieces


def test_package_data_budget():
    files = [p for root in (MINI_ROOT, FULL_ROOT) for p in root.rglob("*") if p.is_file()]
    assert sum(p.stat().st_size for p in files) <= 20 * 2 ** 20
    assert max(p.stat().st_size for p in files) <= 10 * 2 ** 20


def test_parts_must_hold_different_objects(tmp_path):
    from dgtr.data.fixture import make_fixture

    make_fixture(tmp_path / "a", grasps_per_object=2, seed=0)
    make_fixture(tmp_path / "b", grasps_per_object=2, seed=0)
    ds = DexGraspNetDataset(tmp_path / "a", parts=(DexGraspNetDataset(tmp_path / "b"),))
    with pytest.raises(DatasetError, match="in both"):
        ds.codes


def test_parts_resolve_paths(tmp_path):
    from dgtr.data.fixture import make_fixture

    make_fixture(tmp_path / "a", grasps_per_object=2, seed=0)
    b = DexGraspNetDataset(tmp_path / "a")
    code = b.codes[0]
    (tmp_path / "c" / "dataset").mkdir(parents=True)
    ds = DexGraspNetDataset(tmp_path / "c", parts=(b,))
    assert ds.codes == b.codes
    assert ds.grasp_path(code) == b.grasp_path(code) and ds.mesh_path(code) == b.mesh_path(code)
    assert torch.equal(ds.grasps(code).joints, b.grasps(code).joints)
    with pytest.raises(DatasetError, match="no grasp file"):
        ds.records("nope")
