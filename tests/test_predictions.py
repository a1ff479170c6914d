"""``file:PATH``: anyone's predictions, scored like any method (baselines/predictions.py)."""
import csv
import json

import numpy as np
import pytest
import torch

from dgtr.learning.method import MethodError, Observation
from baselines.predictions import Predictions, load_predictions, save_prediction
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
