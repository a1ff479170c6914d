"""`bench run` end to end on a generated fixture: files, columns, a failing control."""
import csv
import json

import pytest

from bench.cli import main
from bench.summary import SUMMARY_COLUMNS
from dgtr.data.fixture import make_fixture


def _expected_grasps(root, n_objects: int, k: int) -> int:
    """--grasps-per-object K keeps the first K grasps of each (object, scale)."""
    import torch

    from dgtr.data.dexgraspnet import DexGraspNetDataset
    from dgtr.grasp import group_by_scale

    ds = DexGraspNetDataset(root)
    return sum(min(k, len(idx)) for c in ds.codes[:n_objects]
               for idx in group_by_scale(ds.grasps(c, dtype=torch.float64).scale).values())


@pytest.fixture(scope="module")
def fixture_root(tmp_path_factory):
    return make_fixture(tmp_path_factory.mktemp("fx"), grasps_per_object=3)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, fixture_root):
    root = fixture_root
    out = tmp_path_factory.mktemp("out")
    assert main(["run", "--dataset", f"dexgraspnet:{root}", "--methods", "gt", "--max-objects", "2",
                 "--grasps-per-object", "2", "--workers", "1", "--out", str(out),
                 "--set", "hold_time=0.2"]) == 0
    return out


def test_outputs(run_dir, fixture_root):
    n = _expected_grasps(fixture_root, 2, 2)
    assert n == 6  # box: 3 scales x 1 grasp; cylinder: 1 + min(2, 2)
    rows = list(csv.DictReader((run_dir / "summary.csv").open()))
    assert list(rows[0]) == SUMMARY_COLUMNS
    assert rows[0]["method"] == "gt" and rows[0]["n_objects"] == "2" and rows[0]["n_grasps"] == str(n)
    grasps = list(csv.DictReader((run_dir / "grasps.csv").open()))
    assert len(grasps) == n and {"held_+x", "held_-z", "reason", "q1", "pen_cm"} <= set(grasps[0])
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert manifest["protocol"]["name"] == "dexgraspnet" and manifest["protocol"]["hold_time"] == 0.2
    assert manifest["git_commit"] and "mujoco" in manifest["versions"]


def test_hands_in_the_air_do_not_hold(run_dir):
    # the fixture's hands hover 3 cm off their objects: nothing is held, no torque balance
    rows = list(csv.DictReader((run_dir / "summary.csv").open()))
    assert float(rows[0]["success_any"]) == 0.0 and float(rows[0]["eta_tb"]) == 0.0
    grasps = list(csv.DictReader((run_dir / "grasps.csv").open()))
    assert all(g["reason"] for g in grasps)


def test_bad_arguments(tmp_path, capsys, monkeypatch):
    import dgtr.data.mini

    monkeypatch.setattr(dgtr.data.mini, "MINI_ROOT", tmp_path / "nowhere")
    assert main(["run", "--dataset", "mini", "--methods", "gt", "--out", str(tmp_path)]) == 1
    assert "bench build-mini" in capsys.readouterr().err
    monkeypatch.undo()
    assert main(["run", "--dataset", "nope:x", "--methods", "gt", "--out", str(tmp_path)]) == 1
    assert "unknown kind 'nope'" in capsys.readouterr().err
    root = make_fixture(tmp_path / "fx", grasps_per_object=1)
    # usage errors exit 2 (bench.cli's exit codes), bad data 1
    assert main(["run", "--dataset", f"dexgraspnet:{root}", "--methods", "gtt", "--out", str(tmp_path)]) == 2
    assert "Did you mean gt" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["run", "--dataset", f"dexgraspnet:{root}", "--methods", "gt", "--workers", "0", "--out", str(tmp_path)])
    assert e.value.code == 2
    assert main(["run", "--dataset", f"dexgraspnet:{root}", "--methods", "gt", "--set", "nonsense=1",
                 "--out", str(tmp_path)]) == 2


def test_nan_grasp_fails_and_the_run_goes_on(tmp_path):
    import torch

    from dgtr.data.dexgraspnet import DexGraspNetDataset, write_grasps

    root = make_fixture(tmp_path / "fx", grasps_per_object=2)
    ds = DexGraspNetDataset(root)
    code = ds.codes[0]
    g = ds.grasps(code, dtype=torch.float64)
    j = g.joints.clone()
    j[1, 3] = float("nan")
    write_grasps(root, code, type(g)(g.translation, g.rotation, j, g.scale))
    out = tmp_path / "out"
    assert main(["run", "--dataset", str(root), "--methods", "gt", "--max-objects", "1", "--workers", "1",
                 "--out", str(out), "--set", "hold_time=0.2"]) == 0
    rows = list(csv.DictReader((out / "grasps.csv").open()))
    bad = [r for r in rows if r["reason"] == "invalid_input"]
    assert len(bad) == 1 and bad[0]["q1"] == "0.000000" and bad[0]["pen_cm"] == "nan"
    good = next(r for r in rows if r["reason"] != "invalid_input")
    summary = next(csv.DictReader((out / "summary.csv").open()))
    assert summary["n_grasps"] == "2"
    valid_np = float(good["pen_cm"]) < 0.5
    assert float(summary["eta_np"]) == 50.0 * valid_np  # the NaN grasp is never non-penetrating


def test_summary_aggregates_match_the_per_grasp_and_per_object_files(run_dir):
    import numpy as np

    s = next(csv.DictReader((run_dir / "summary.csv").open()))
    g = list(csv.DictReader((run_dir / "grasps.csv").open()))
    o = list(csv.DictReader((run_dir / "objects.csv").open()))
    q1 = np.array([float(r["q1"]) for r in g])
    pen = np.array([float(r["pen_cm"]) for r in g])
    depth = np.array([float(r["hand_depth_cm"]) for r in g])
    assert float(s["q1"]) == pytest.approx(q1.mean(), abs=1e-4)
    assert float(s["pen_cm"]) == pytest.approx(pen.mean(), abs=1e-4)
    assert float(s["hand_depth_cm"]) == pytest.approx(depth.mean(), abs=1e-4)
    assert float(s["eta_np"]) == pytest.approx(100 * ((pen < 0.5) & (depth < 0.5)).mean(), abs=1e-3)
    for k in ("delta_t", "delta_r", "delta_q"):  # averaged over objects, not grasps
        assert float(s[k]) == pytest.approx(np.mean([float(r[k]) for r in o]), abs=1e-3)
        assert float(s[k]) >= 100 / 16 - 1e-9


def test_objects_option_selects_codes(fixture_root, tmp_path, capsys):
    """``--objects`` keeps only the named codes (list, text file, JSON split key); unknown
    codes and empty lists are refused with one line."""
    from dgtr.data.specs import open_dataset

    codes = open_dataset(f"dexgraspnet:{fixture_root}").codes
    (tmp_path / "split.json").write_text(json.dumps({"train": codes[:-1], "val": codes[-1:]}))
    out = tmp_path / "o"
    assert main(["run", "--dataset", f"dexgraspnet:{fixture_root}", "--methods", "gt", "--grasps-per-object", "1",
                 "--objects", f"@{tmp_path / 'split.json'}:val", "--workers", "1", "--out", str(out),
                 "--set", "hold_time=0.2"]) == 0
    assert {r["object"] for r in csv.DictReader((out / "objects.csv").open())} == {codes[-1]}
    for objects, needle in (("nope", "not in"), (f"@{tmp_path / 'split.json'}:test", "no key"), (",", "no object")):
        rc = main(["run", "--dataset", f"dexgraspnet:{fixture_root}", "--methods", "gt", "--objects", objects,
                   "--out", str(tmp_path / "x")])
        err = capsys.readouterr().err
        assert rc == 2 and needle in err and err.count("\n") == 1, err


def test_clouds_are_sampled_only_for_methods_that_read_them(fixture_root, tmp_path, monkeypatch):
    """gt and file: read only code and scale (``uses_points = False``): a run of only them
    samples no observation cloud, and its tables equal those of a run that does."""
    from dgtr.objects.model import ObjectModel

    calls = []
    real = ObjectModel.surface_points

    def spy(self, n=4096, *, seed=0, **kw):
        calls.append(seed)
        return real(self, n, seed=seed, **kw)

    monkeypatch.setattr(ObjectModel, "surface_points", spy)
    base = ["run", "--dataset", f"dexgraspnet:{fixture_root}", "--max-objects", "1", "--grasps-per-object", "1",
            "--set", "hold_time=0.2", "--workers", "1", "--timing-objects", "0", "--seed", "5"]
    assert main([*base, "--methods", "gt", "--out", str(tmp_path / "gt")]) == 0
    assert 5 not in calls  # the penetration points (their own fixed seed) only
    with_points = [*base, "--methods", "gt,dgtr", "--method-arg", "dgtr.tta=False", "--out", str(tmp_path / "both")]
    assert main(with_points) == 0
    assert 5 in calls  # dgtr reads the cloud

    def rows(path):
        return [{k: v for k, v in r.items() if k != "sim_seconds"} for r in csv.DictReader(path.open())
                if r["method"] == "gt"]
    assert rows(tmp_path / "gt" / "grasps.csv") == rows(tmp_path / "both" / "grasps.csv")
