"""``file:PATH``: anyone's predictions, scored like any method (baselines/predictions.py)."""
import csv
import inspect
import json
import re
import zipfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from dgtr.learning.method import MethodError, Observation
from baselines.predictions import DEFAULT_N_GRASPS, Predictions, load_predictions, save_prediction
from dgtr.learning.registry import build_method, parse_method_specs
from bench.cli import main
from dgtr.data.dexgraspnet import write_grasps
from dgtr.data.specs import open_dataset
from dgtr.grasp import GraspBatch
from dgtr.hand.joints import JOINT_NAMES


def _rows(path, label):
    rows = list(csv.DictReader(path.open()))
    return [{k: v for k, v in r.items() if k != "method"} for r in rows if r["method"] == label]


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    """gt on one mini:test object, then its exported predictions scored as file:."""
    a, b = tmp_path_factory.mktemp("a"), tmp_path_factory.mktemp("b")
    common = ["--dataset", "mini:test", "--max-objects", "1", "--grasps-per-object", "5", "--workers", "1"]
    assert main(["run", "--methods", "gt", *common, "--out", str(a)]) == 0
    assert main(["run", "--methods", f"file:{a / 'predictions' / 'gt'}", *common, "--out", str(b)]) == 0
    return a, b


def test_exported_predictions_score_the_same_row(scored):
    a, b = scored
    assert (a / "predictions" / "gt").is_dir()
    first, again = _rows(a / "grasps.csv", "gt"), _rows(b / "grasps.csv", "file-gt")
    assert len(first) == 5 and first == again
    assert any(r["success_all"] == "1" for r in first)  # real grasps, not a row of zeros
    wall = ("method", "t_inf_ms")  # t_inf_ms: wall time (reading a file is faster than gt's lookup)
    s1 = {k: v for k, v in next(csv.DictReader((a / "summary.csv").open())).items() if k not in wall}
    s2 = {k: v for k, v in next(csv.DictReader((b / "summary.csv").open())).items() if k not in wall}
    assert s1 == s2
    m = json.loads((b / "manifest.json").read_text())["methods"][0]
    assert m["unknown_objects"] == [] and m["n_predicted"] == 5 and len(m["predictions_sha256"]) == 64


def _some_grasps(n, scale, seed=0):
    g = torch.Generator().manual_seed(seed)
    q, _ = torch.linalg.qr(torch.randn(n, 3, 3, generator=g, dtype=torch.float64))
    q = q * torch.linalg.det(q).sign()[:, None, None]
    return GraspBatch(torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.1, q,
                      torch.rand(n, 22, generator=g, dtype=torch.float64) * 0.3, torch.full((n,), scale,
                                                                                           dtype=torch.float64))


def test_every_layout_reads_the_same_grasps(tmp_path):
    a, b = _some_grasps(3, 0.1, 1), _some_grasps(2, 0.08, 2)
    save_prediction(tmp_path / "folder" / "obj-a.npz", a)
    save_prediction(tmp_path / "folder" / "obj-b.npz", b)
    both = GraspBatch.cat([a, b])
    np.savez(tmp_path / "one.npz", code=np.array(["obj-a"] * 3 + ["obj-b"] * 2),
             **{k: getattr(both, k).numpy() for k in ("scale", "translation", "rotation", "joints")})
    write_grasps(tmp_path / "dgn", "obj-a", a)
    write_grasps(tmp_path / "dgn", "obj-b", b)
    keys = ["code", "scale", "WRJTx", "WRJTy", "WRJTz", "WRJRx", "WRJRy", "WRJRz", *JOINT_NAMES]
    with (tmp_path / "p.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, keys)
        w.writeheader()
        for code, g in (("obj-a", a), ("obj-b", b)):
            for qp, s in zip(g.to_qpos(), g.scale.tolist()):
                w.writerow(dict(code=code, scale=repr(s), **{k: repr(v) for k, v in qp.items()}))
    (tmp_path / "folder" / "obj-c.npz.tmp.npz").write_bytes(b"a crash's leftover")  # ignored
    for path in ("folder", "one.npz", "dgn", "p.csv"):
        got = load_predictions(tmp_path / path)
        assert sorted(got) == ["obj-a", "obj-b"], path
        for code, ref in (("obj-a", a), ("obj-b", b)):
            g = got[code]
            tol = 1e-9 if path in ("dgn", "p.csv") else 0  # via Euler angles
            for k in ("translation", "rotation", "joints", "scale"):
                assert torch.allclose(getattr(g, k).double(), getattr(ref, k), atol=tol, rtol=0), (path, k)


def test_missing_objects_score_zero_and_unknown_ones_are_reported(tmp_path, capsys):
    ds = open_dataset("mini:test")
    code = ds.codes[0]
    scale = float(ds.grasps(code).scale[0])
    save_prediction(tmp_path / f"{code}.npz", _some_grasps(2, scale))
    save_prediction(tmp_path / "not-in-the-dataset.npz", _some_grasps(4, 0.1))
    m = build_method("file:" + str(tmp_path), dataset=ds)
    assert isinstance(m, Predictions) and m.unknown_objects == ["not-in-the-dataset"]
    assert "4 predicted grasps for 1 object(s) the dataset does not have" in capsys.readouterr().err
    pts = torch.zeros(8, 3)
    out = m.predict([Observation(code, scale, pts, pts), Observation(ds.codes[1], 0.1, pts, pts)], seed=0)
    assert len(out[0]) == 2 and len(out[1]) == 0 and out[1].scale.shape == (0,)
    assert m.describe()["unknown_objects"] == ["not-in-the-dataset"]


def test_labels_and_bad_input(tmp_path):
    (spec,) = parse_method_specs("file:/some/where/my_method.npz")
    assert spec.label == "file-my_method" and spec.spec == "file:/some/where/my_method.npz"
    (spec,) = parse_method_specs("mine=file:/x/p.csv")
    assert spec.label == "mine" and spec.spec == "file:/x/p.csv"
    with pytest.raises(MethodError, match="no such predictions"):
        load_predictions(tmp_path / "absent.npz")
    np.savez(tmp_path / "bad.npz", code=np.array(["a"]), scale=np.ones(1))
    with pytest.raises(MethodError, match="missing array"):
        load_predictions(tmp_path / "bad.npz")
    (tmp_path / "bad.csv").write_text("code,scale,WRJTx\na,0.1,0\n")
    with pytest.raises(MethodError, match="missing column"):
        load_predictions(tmp_path / "bad.csv")
    (tmp_path / "empty").mkdir()
    with pytest.raises(MethodError, match="no <code>.npz"):
        load_predictions(tmp_path / "empty")


# --------------------------------------------------------------------------- inputs that can only be mistakes
def _npz_arrays(g):
    return {k: getattr(g, k).numpy() for k in ("scale", "translation", "rotation", "joints")}


def _write_csv(path, rows, encoding="utf-8"):
    keys = ["code", "scale", "WRJTx", "WRJTy", "WRJTz", "WRJRx", "WRJRy", "WRJRz", *JOINT_NAMES]
    lines = [",".join(keys)] + [",".join([code, repr(s), *(repr(v) for v in qp.values())]) for code, s, qp in rows]
    path.write_bytes(("\n".join(lines) + "\n").encode(encoding))


def _qpos_rows(code, g):
    keys = ["WRJTx", "WRJTy", "WRJTz", "WRJRx", "WRJRy", "WRJRz", *JOINT_NAMES]
    return [(code, s, {k: qp[k] for k in keys}) for qp, s in zip(g.to_qpos(), g.scale.tolist())]


def test_a_csv_without_grasp_rows_is_an_error(tmp_path):
    (tmp_path / "empty.csv").write_text("")
    _write_csv(tmp_path / "header.csv", [])
    for name in ("empty.csv", "header.csv"):
        with pytest.raises(MethodError, match="no grasp rows"):
            load_predictions(tmp_path / name)


def test_an_empty_dataset_folder_is_an_error(tmp_path):
    save_prediction(tmp_path / "beside" / "obj-a.npz", _some_grasps(2, 0.1))
    (tmp_path / "beside" / "dataset").mkdir()
    with pytest.raises(MethodError, match=r"both a dataset/ folder \(0 \.npy files\) and 1 \.npz"):
        load_predictions(tmp_path / "beside")
    (tmp_path / "alone" / "dataset").mkdir(parents=True)
    with pytest.raises(MethodError, match="no <code>.npy files"):
        load_predictions(tmp_path / "alone")
    np.savez(tmp_path / "none.npz", code=np.array([], dtype=str), **_npz_arrays(_some_grasps(0, 0.1)))
    with pytest.raises(MethodError, match=r"holds no grasps \(N = 0\)"):
        load_predictions(tmp_path / "none.npz")


def test_byte_string_codes_name_their_objects(tmp_path):
    g = _some_grasps(3, 0.1)
    np.savez(tmp_path / "bytes.npz", code=np.array([b"obj-a", b"obj-a", b"obj-b"]), **_npz_arrays(g))
    got = load_predictions(tmp_path / "bytes.npz")
    assert sorted(got) == ["obj-a", "obj-b"] and len(got["obj-a"]) == 2
    assert torch.equal(got["obj-b"].joints, g.joints[2:])
    np.savez(tmp_path / "numbers.npz", code=np.array([0, 0, 1]), **_npz_arrays(g))
    with pytest.raises(MethodError, match="'code' must hold the object codes as strings, got int64"):
        load_predictions(tmp_path / "numbers.npz")
    np.savez(tmp_path / "latin1.npz", code=np.array(["café".encode("latin-1")] * 3), **_npz_arrays(g))
    with pytest.raises(MethodError, match="'code' holds bytes that are not UTF-8"):
        load_predictions(tmp_path / "latin1.npz")


def test_joints_in_degrees_are_an_error(tmp_path, capsys):
    g = _some_grasps(3, 0.1)
    degrees = GraspBatch(g.translation, g.rotation, torch.rad2deg(g.joints + 0.2), g.scale)  # up to ~28 degrees
    save_prediction(tmp_path / "deg" / "obj-a.npz", degrees)
    with pytest.raises(MethodError, match=r"obj-a: 3 of 3 grasps have a joint beyond 2 pi.*must be radians"):
        load_predictions(tmp_path / "deg")
    _write_csv(tmp_path / "deg.csv", _qpos_rows("obj-a", degrees))
    with pytest.raises(MethodError, match="must be radians"):
        load_predictions(tmp_path / "deg.csv")
    # within 2 pi but far outside every joint's limits: scored, with a warning
    far = GraspBatch(g.translation, g.rotation, torch.full_like(g.joints, -2.5), g.scale)
    save_prediction(tmp_path / "far" / "obj-a.npz", far)
    m = Predictions(path=str(tmp_path / "far"), dataset=SimpleNamespace(codes=["obj-a"]))
    assert "66 of 66 joint values are more than 0.5 rad outside the hand's limits" in capsys.readouterr().err
    save_prediction(tmp_path / "near" / "obj-a.npz", g)
    Predictions(path=str(tmp_path / "near"), dataset=SimpleNamespace(codes=["obj-a"]))
    assert capsys.readouterr().err == ""
    assert len(m.grasps["obj-a"]) == 3


def test_upper_case_npz_files_are_read(tmp_path):
    a, b = _some_grasps(2, 0.1, 1), _some_grasps(3, 0.1, 2)
    save_prediction(tmp_path / "mixed" / "obj-a.npz", a)
    save_prediction(tmp_path / "mixed" / "obj-b.NPZ", b)
    got = load_predictions(tmp_path / "mixed")
    assert sorted(got) == ["obj-a", "obj-b"] and torch.equal(got["obj-b"].joints, b.joints)
    save_prediction(tmp_path / "upper" / "obj-b.NPZ", b)
    assert sorted(load_predictions(tmp_path / "upper")) == ["obj-b"]
    save_prediction(tmp_path / "mixed" / "obj-a.NPZ", a)
    with pytest.raises(MethodError, match="obj-a have two files"):
        load_predictions(tmp_path / "mixed")


def test_a_csv_that_is_not_utf8_is_a_one_line_error(tmp_path, capsys):
    rows = _qpos_rows("café", _some_grasps(2, 0.1))
    _write_csv(tmp_path / "latin1.csv", rows, encoding="latin-1")
    with pytest.raises(MethodError, match=r"latin1.csv: not UTF-8 text .*save the CSV as UTF-8"):
        load_predictions(tmp_path / "latin1.csv")
    rc = main(["run", "--dataset", "mini:test", "--methods", f"file:{tmp_path / 'latin1.csv'}",
               "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert rc == 1 and "not UTF-8 text" in err and err.count("\n") == 1, err
    _write_csv(tmp_path / "bom.csv", rows, encoding="utf-8-sig")  # a spreadsheet's UTF-8, with a byte-order mark
    assert sorted(load_predictions(tmp_path / "bom.csv")) == ["café"]


# --------------------------------------------------------------------------- the grasp cap
def test_file_methods_keep_the_default_grasp_count_of_the_others(tmp_path, capsys):
    from baselines.common import Baseline

    assert inspect.signature(Baseline.__init__).parameters["n_grasps"].default == DEFAULT_N_GRASPS == 16
    many = _some_grasps(20, 0.1)
    save_prediction(tmp_path / "obj-a.npz", GraspBatch.cat([many, _some_grasps(5, 0.08)]))
    ds = SimpleNamespace(codes=["obj-a"])
    obs = [Observation("obj-a", 0.1, torch.zeros(0, 3), torch.zeros(0, 3)),
           Observation("obj-a", 0.08, torch.zeros(0, 3), torch.zeros(0, 3))]
    m = build_method("file:" + str(tmp_path), dataset=ds)
    err = capsys.readouterr().err
    assert "1 (object, scale) pair(s) hold more than 16 grasps (up to 20)" in err and "4 left out" in err
    first, small = m.predict(obs, seed=0)
    assert torch.equal(first.joints, many.joints[:16]) and len(small) == 5  # the first 16, in file order
    assert m.describe()["n_grasps"] == 16 and m.describe()["n_over_cap"] == 4
    everything = build_method("file:" + str(tmp_path), {"n_grasps": None}, dataset=ds)
    assert "all scored (n_grasps=None)" in capsys.readouterr().err
    assert len(everything.predict(obs, seed=0)[0]) == 20 and everything.describe()["n_over_cap"] == 0
    assert len(build_method("file:" + str(tmp_path), {"n_grasps": 3}, dataset=ds).predict(obs, seed=0)[1]) == 3
    with pytest.raises(MethodError, match="n_grasps: expected a positive integer or None"):
        build_method("file:" + str(tmp_path), {"n_grasps": 0}, dataset=ds)


# --------------------------------------------------------------------------- docs/outside-predictions.md
OUTSIDE_DOC = Path(__file__).resolve().parents[1] / "docs" / "outside-predictions.md"


def _object_array(values):
    """A list as a 1-D object array (one element each), anything else as a 0-d one."""
    if isinstance(values, list):
        arr = np.empty(len(values), dtype=object)
        arr[:] = values
    else:
        arr = np.empty((), dtype=object)
        arr[()] = values
    return arr


def _released_qpos(qpos):
    """A qpos dict in the released files' key order: the joints, then WRJR*, then WRJT*."""
    order = [*JOINT_NAMES, "WRJRx", "WRJRy", "WRJRz", "WRJTx", "WRJTy", "WRJTz"]
    return {k: float(qpos[k]) for k in order}


def test_dexgraspnet_and_unidexgrasp_releases_convert_and_score(fixture3, tmp_path):
    """Files laid out as DexGraspNet's and UniDexGrasp's releases, written from the fixture's
    own grasps, converted by the page's code, read by file: and scored like gt."""
    from dgtr.data.dexgraspnet import DexGraspNetDataset

    page = {}
    exec(compile("\n".join(re.findall(r"```python\n(.*?)```", OUTSIDE_DOC.read_text(), flags=re.S)),
                 str(OUTSIDE_DOC), "exec"), page)
    ds = DexGraspNetDataset(fixture3)
    code = "fixture-box"
    records, gt = ds.records(code), ds.grasps(code, dtype=torch.float64)
    # DexGraspNet: dataset/<code>.npy, float32 noise on the scale, an extra key
    dgn = [{"qpos": _released_qpos(r["qpos"]), "scale": float(np.float32(r["scale"])), "energy": 1.0}
           for r in records]
    (tmp_path / "dgn" / "dataset").mkdir(parents=True)
    np.save(tmp_path / "dgn" / "dataset" / f"{code}.npy", _object_array(dgn), allow_pickle=True)
    # UniDexGrasp: <source>/<name>/<NNNNN>.npz, one grasp each, qpos pickled, the inverse scale
    for i, r in enumerate(records):
        folder = tmp_path / "udg" / "fixture" / "box"
        folder.mkdir(parents=True, exist_ok=True)
        np.savez(folder / f"{i:05d}.npz", qpos=_object_array(_released_qpos(r["qpos"])),
                 scale=np.array(np.float32(1 / r["scale"])), plane=np.array([0.0, 0.0, 1.0, 0.05]))
    with zipfile.ZipFile(tmp_path / "udg" / "fixture" / "box" / "00000.npz") as z:
        assert sorted(z.namelist()) == ["plane.npy", "qpos.npy", "scale.npy"]
    page["dexgraspnet_to_folder"](tmp_path / "dgn", tmp_path / "dgn_npz")
    page["unidexgrasp_to_folder"](tmp_path / "udg", tmp_path / "udg_npz")

    for path in ("dgn", "dgn_npz", "udg_npz"):  # layout 3 as released, and the two conversions (layout 1)
        got = load_predictions(tmp_path / path)
        assert sorted(got) == [code], path
        g = got[code]
        for k in ("translation", "rotation", "joints"):  # the page's Euler angles are file:'s
            assert torch.allclose(getattr(g, k), getattr(gt, k), atol=1e-12, rtol=0), (path, k)
        tol = 1e-7 if path.startswith("dgn") else 0  # float32 noise; UniDexGrasp's inverse is rounded back
        assert torch.allclose(g.scale, gt.scale, atol=tol, rtol=0), path
        m = Predictions(path=str(tmp_path / path), dataset=ds)
        obs = [Observation(code, s, torch.zeros(0, 3), torch.zeros(0, 3)) for s in sorted(set(gt.scale.tolist()))]
        assert [len(p) for p in m.predict(obs, seed=0)] == [int((gt.scale == o.scale).sum()) for o in obs], path

    common = ["--dataset", f"dexgraspnet:{fixture3}", "--max-objects", "1", "--workers", "1", "--timing-objects", "0",
              "--set", "hold_time=0.2"]
    out = tmp_path / "run"
    assert main(["run", "--methods", f"gt,udg=file:{tmp_path / 'udg_npz'}", *common, "--out", str(out)]) == 0
    assert _rows(out / "grasps.csv", "udg") == _rows(out / "grasps.csv", "gt") != []
