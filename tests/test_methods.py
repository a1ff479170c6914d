"""The method interface: observations in, grasps out; methods from outside the package
(module:Class and entry points), options, self-description, checkpoints."""
from __future__ import annotations

import csv
import json
import sys
import textwrap

import pytest
import torch

from dgtr.learning.checkpoint import CheckpointError, checkpoint_digest, load_checkpoint, save_checkpoint
from dgtr.learning.method import MethodError
from dgtr.learning.registry import build_method, get_method_class, parse_method_specs
from bench.cli import main
from dgtr.data.fixture import make_fixture

OUTSIDE = textwrap.dedent('''
    """A user's own method, outside the package: palms on a ring around the cloud's
    centre at a radius read from a checkpoint."""
    import math

    import torch

    from dgtr.learning.checkpoint import load_checkpoint
    from dgtr.learning.method import GraspMethod
    from dgtr.grasp import GraspBatch


    class RingMethod(GraspMethod):
        def __init__(self, *, checkpoint, n_grasps=3, device="cpu"):
            config, state = load_checkpoint(checkpoint, method="ring")
            self.model = torch.nn.Linear(1, 1)
            self.model.load_state_dict(state)
            self.n, self.device, self.lift = n_grasps, device, config["lift"]

        def predict(self, observations, *, seed):
            out = []
            for o in observations:
                c = o.points.mean(0).double()
                r = float(self.model.bias.detach()) * o.scale
                ang = torch.arange(self.n, dtype=torch.float64) * 2 * math.pi / self.n
                t = c + torch.stack([r * ang.cos(), r * ang.sin(), torch.full_like(ang, self.lift)], 1)
                out.append(GraspBatch(t, torch.eye(3, dtype=torch.float64).repeat(self.n, 1, 1),
                                      torch.zeros(self.n, 22, dtype=torch.float64),
                                      torch.full((self.n,), o.scale, dtype=torch.float64)))
            return out
''')


@pytest.fixture()
def outside(tmp_path, monkeypatch):
    """``ring_method.py`` importable from ``tmp_path``, and its checkpoint."""
    (tmp_path / "ring_method.py").write_text(OUTSIDE)
    monkeypatch.syspath_prepend(str(tmp_path))
    lin = torch.nn.Linear(1, 1)
    with torch.no_grad():
        lin.bias.fill_(3.0)
    ckpt = save_checkpoint(tmp_path / "ckpt", method="ring", config=dict(lift=0.0), state_dict=lin.state_dict())
    yield tmp_path, ckpt
    sys.modules.pop("ring_method", None)


@pytest.fixture(scope="module")
def fixture_root(tmp_path_factory):
    return make_fixture(tmp_path_factory.mktemp("fx"), grasps_per_object=2)


def _run(fixture_root, out, *args):
    return main(["run", "--dataset", str(fixture_root), "--max-objects", "1", "--workers", "1",
                 "--set", "hold_time=0.2", "--out", str(out), *args])


def test_outside_method_by_module_path_runs_end_to_end(outside, fixture_root, tmp_path):
    _, ckpt = outside
    out = tmp_path / "out"
    assert _run(fixture_root, out, "--methods", "gt,ring=ring_method:RingMethod",
                "--method-arg", f"ring.checkpoint={ckpt}", "--method-arg", "ring.n_grasps=4") == 0
    rows = {r["method"]: r for r in csv.DictReader((out / "summary.csv").open())}
    assert set(rows) == {"gt", "ring"}
    n_scales = len({r["scale"] for r in csv.DictReader((out / "grasps.csv").open()) if r["method"] == "gt"})
    assert rows["ring"]["n_grasps"] == str(4 * n_scales)  # 4 per observation, one observation per scale
    manifest = json.loads((out / "manifest.json").read_text())
    ring = next(m for m in manifest["methods"] if m["label"] == "ring")
    assert ring["cls"] == "ring_method:RingMethod" and ring["options"]["n_grasps"] == 4
    assert ring["checkpoint_sha256"] == checkpoint_digest(ckpt) and ring["n_parameters"] == 2
    gt = next(m for m in manifest["methods"] if m["label"] == "gt")
    assert gt["name"] == "gt" and gt["n_parameters"] is None


def test_outside_method_by_entry_point(outside, monkeypatch):
    site, ckpt = outside
    dist = site / "ring_method-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: ring-method\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[dgtr_bench.methods]\nring = ring_method:RingMethod\n"
                                           "gt = ring_method:RingMethod\n")
    from dgtr.learning.registry import available_methods

    assert "ring" in available_methods()
    m = build_method("ring", dict(checkpoint=str(ckpt)))
    assert type(m).__name__ == "RingMethod"
    with pytest.raises(MethodError, match="collide: .*ring_method:RingMethod.*baselines.ground_truth:GroundTruth|collide: .*GroundTruth.*RingMethod"):
        get_method_class("gt")


def test_predict_contract(outside, fixture_root):
    from bench.evaluate import observations
    from dgtr.data.dexgraspnet import DexGraspNetDataset

    ds = DexGraspNetDataset(fixture_root)
    code = ds.codes[0]
    obs = observations(code, ds.load_object(code), ds.grasps(code).scale, n_points=256)
    assert all(o.points.shape == (256, 3) and o.points.dtype == torch.float32 for o in obs)
    scales = [o.scale for o in obs]
    assert scales == sorted(set(scales))
    out = build_method("gt", dataset=ds).predict(obs, seed=0)
    assert [len(g) for g in out] and all(torch.allclose(g.scale, torch.tensor(o.scale, dtype=g.scale.dtype))
                                          for g, o in zip(out, obs))
    assert sum(len(g) for g in out) == len(ds.grasps(code))


def test_method_specs_and_options(outside):
    _, ckpt = outside
    specs = parse_method_specs("gt, mine=ring_method:RingMethod,ring_method:RingMethod",
                               [f"mine.checkpoint={ckpt}", "mine.n_grasps=2", "RingMethod.device='cuda'"])
    assert [s.label for s in specs] == ["gt", "mine", "RingMethod"]
    assert specs[1].options == dict(checkpoint=str(ckpt), n_grasps=2) and specs[2].options == dict(device="cuda")
    with pytest.raises(MethodError, match="listed twice"):
        parse_method_specs("gt,gt")
    with pytest.raises(MethodError, match="no method labelled 'dgtr'"):
        parse_method_specs("gt", ["dgtr.checkpoint=x"])
    with pytest.raises(MethodError, match="LABEL.KEY=VALUE"):
        parse_method_specs("gt", ["checkpoint=x"])
    with pytest.raises(MethodError, match="unknown option.*accepts checkpoint, n_grasps, device"):
        build_method("ring_method:RingMethod", dict(checkpoint=str(ckpt), lr=1))
    with pytest.raises(MethodError, match="missing option.*checkpoint"):
        build_method("ring_method:RingMethod", {})
    with pytest.raises(MethodError, match="cannot import module 'no_such_module'"):
        build_method("no_such_module:X")
    with pytest.raises(MethodError, match="Did you mean gt"):
        build_method("gtt")


def test_method_arg_booleans_are_booleans():
    """``--method-arg dgtr.tta_moderate_translation=false`` once reached AB-TTA as the string
    ``'false'``, which the bool field took as true: the option silently did nothing."""
    from dgtr.learning.method import prefixed_options
    from dgtr.model.tta import TTAConfig

    specs = parse_method_specs("a=dgtr,b=dgtr", ["a.tta_moderate_translation=false", "b.tta=FALSE",
                                                 "a.tta_steps=50", "a.tta_tau=0.02"])
    assert specs[0].options == dict(tta_moderate_translation=False, tta_steps=50, tta_tau=0.02)
    assert specs[1].options == dict(tta=False)
    cfg = prefixed_options(specs[0].options, TTAConfig, method="dgtr", others="")
    assert cfg.moderate_translation is False and cfg.steps == 50
    assert isinstance(prefixed_options(dict(tta_beta_t=1), TTAConfig, method="dgtr", others="").beta_t, float)
    for bad in (dict(tta_moderate_translation="false"), dict(tta_steps=2.5), dict(tta_steps=True),
                dict(tta_distance=3)):
        with pytest.raises(MethodError, match="expected an? "):
            prefixed_options(bad, TTAConfig, method="dgtr", others="")
    with pytest.raises(MethodError, match="tta: expected a bool, got 'no'"):
        build_method("dgtr", dict(tta="no"))
    # the file: spec's own checks hold without building it too (bench experiment's row check)
    from dgtr.learning.registry import check_method_options

    with pytest.raises(MethodError, match="give the predictions' path"):
        check_method_options("file:", {})
    with pytest.raises(MethodError, match="drop the path option"):
        check_method_options("file:a.npz", {"path": "b"})


def test_bench_run_refuses_bad_method_lines(fixture_root, tmp_path, capsys):
    assert _run(fixture_root, tmp_path / "a", "--methods", "gt,gt") == 2  # usage: exit 2
    assert "listed twice" in capsys.readouterr().err
    assert _run(fixture_root, tmp_path / "b", "--methods", "gt", "--method-arg", "gt.k=1") == 2
    assert "unknown option(s) k" in capsys.readouterr().err


def test_checkpoint_round_trip_and_refusals(tmp_path):
    state = {"w": torch.arange(6.0).reshape(2, 3), "b": torch.zeros(2)}
    path = save_checkpoint(tmp_path / "c", method="dgtr", config=dict(layers=4), state_dict=state, meta=dict(step=7))
    config, loaded = load_checkpoint(path, method="dgtr")
    assert config == dict(layers=4) and torch.equal(loaded["w"], state["w"])
    assert json.loads((path / "config.json").read_text())["meta"] == dict(step=7)
    d = checkpoint_digest(path)
    assert len(d) == 64 and d == checkpoint_digest(path)
    with pytest.raises(CheckpointError, match="of method 'dgtr', not 'ddg'"):
        load_checkpoint(path, method="ddg")
    with pytest.raises(CheckpointError, match="not a checkpoint"):
        load_checkpoint(tmp_path / "nowhere")
    with pytest.raises(CheckpointError, match="str -> tensor"):
        save_checkpoint(tmp_path / "d", method="x", config={}, state_dict={"w": [1, 2]})


class _Boom:
    def __reduce__(self):
        import os

        return (os.system, ("touch PWNED",))


def test_checkpoint_never_executes_pickled_code(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = save_checkpoint(tmp_path / "c", method="x", config={}, state_dict={"w": torch.zeros(1)})
    torch.save({"w": _Boom()}, path / "weights.pt")  # a hostile weights file
    with pytest.raises(CheckpointError, match="refused or unreadable weights"):
        load_checkpoint(path)
    assert not (tmp_path / "PWNED").exists()


def test_bench_train_names_what_it_can_train(tmp_path, capsys):
    """`bench train` takes the names the registry gives a recipe; others are refused with
    the list (exit 2), a method that learns nothing by name."""
    from dgtr.learning.registry import get_recipe, trainable_methods

    assert set(trainable_methods()) == {"dgtr", "ddg", "grasptta", "unidexgrasp", "scenediffuser", "contactnet"}
    assert get_recipe("ddg").name == "ddg" and get_recipe("contactnet").name == "contactnet"
    assert main(["train", "ddgg", "--out", str(tmp_path / "a")]) == 2
    assert "Did you mean ddg?" in capsys.readouterr().err
    assert main(["train", "gt", "--out", str(tmp_path / "b")]) == 2
    assert "'gt' has no training recipe" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
