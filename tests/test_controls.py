"""Issue 25, item 1: the judge canaries ``control:palm-offset[=M]``, ``control:open-hand``
and ``control:other-object`` -- the dataset's own grasps made into near misses, as
methods of any ``bench run``, and the same controls as ``bench validate-judge``'s.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest
import torch

from bench.cli import main
from dgtr.data.specs import open_dataset
from dgtr.grasp import GraspBatch
from dgtr.learning.method import Observation
from dgtr.learning.registry import build_method, parse_method_specs

CONTROL_SPECS = "control:palm-offset,control:open-hand,control:other-object"


@pytest.fixture(scope="module")
def mini():
    return open_dataset("mini:test")


def _observation(ds, code: str) -> Observation:
    scale = float(ds.grasps(code).scale[0])
    return Observation(code=code, scale=scale, points=torch.zeros(0, 3), normals=torch.zeros(0, 3))


def _kind(code: str) -> str:
    return code.rsplit("-", 1)[0] if code.startswith("proc-") else code


# ---------------------------------------------------------------------- the perturbations
def test_palm_offset_backs_the_palm_off_along_its_approach_axis():
    from bench.controls import palm_offset

    # the palm faces its local -y; here -y points from the palm at (0, 0.1, 0) to the object at the origin
    g = GraspBatch(torch.tensor([[0.0, 0.1, 0.0]], dtype=torch.float64), torch.eye(3, dtype=torch.float64)[None],
                   torch.full((1, 22), 0.2, dtype=torch.float64), torch.tensor([0.1], dtype=torch.float64))
    moved = palm_offset(g, 0.05)
    torch.testing.assert_close(moved.translation, torch.tensor([[0.0, 0.15, 0.0]], dtype=torch.float64))
    for f in ("rotation", "joints", "scale"):
        assert torch.equal(getattr(moved, f), getattr(g, f))


def test_palm_offset_moves_every_stored_grasp_away_from_its_object(mini):
    from bench.controls import palm_offset

    g = mini.grasps("proc-bowl-100", dtype=torch.float64)
    moved = palm_offset(g, 0.03)
    step = moved.translation - g.translation
    torch.testing.assert_close(step.norm(dim=1), torch.full((len(g),), 0.03, dtype=torch.float64))
    assert (moved.translation.norm(dim=1) > g.translation.norm(dim=1)).all()  # farther from the object's centre


def test_open_hand_is_the_flat_hand_inside_every_limit(mini):
    from bench.controls import open_hand
    from dgtr.hand.joints import clamp_joints

    g = mini.grasps("proc-bowl-100", dtype=torch.float64)
    opened = open_hand(g)
    assert torch.equal(opened.joints, torch.zeros_like(g.joints))
    assert torch.equal(clamp_joints(opened.joints), opened.joints)
    assert torch.equal(opened.translation, g.translation) and torch.equal(opened.rotation, g.rotation)


def test_the_other_object_is_never_one_of_the_same_kind(mini):
    from bench.controls import other_object_code

    codes = mini.codes
    others = [other_object_code(codes, c) for c in codes]
    assert all(o != c and _kind(o) != _kind(c) for c, o in zip(codes, others)), list(zip(codes, others))
    assert len(set(others)) == len(codes)  # a permutation: every object's grasps serve once


def test_the_other_object_needs_two_objects():
    from bench.controls import other_object_code
    from dgtr.errors import DataError

    with pytest.raises(DataError, match="two objects"):
        other_object_code(["only"], "only")


# ---------------------------------------------------------------------- as methods
def test_specs_labels_and_values():
    specs = parse_method_specs(CONTROL_SPECS + ",control:palm-offset=0.03,mine=control:open-hand")
    assert [s.label for s in specs] == ["control-palm-offset", "control-open-hand", "control-other-object",
                                        "control-palm-offset-0.03", "mine"]
    assert specs[3].spec == "control:palm-offset=0.03"


def test_the_methods_return_the_perturbed_stored_grasps(mini):
    from bench.controls import open_hand, other_object_code, palm_offset

    code = "proc-box-101"
    obs = [_observation(mini, code)]
    gt = build_method("gt", dataset=mini).predict(obs, seed=0)[0]
    near = build_method("control:palm-offset=0.02", dataset=mini)
    assert near.offset == 0.02
    torch.testing.assert_close(near.predict(obs, seed=0)[0].translation, palm_offset(gt, 0.02).translation)
    assert torch.equal(build_method("control:open-hand", dataset=mini).predict(obs, seed=0)[0].joints,
                       open_hand(gt).joints)
    other = build_method("control:other-object", dataset=mini).predict(obs, seed=0)[0]
    theirs = mini.grasps(other_object_code(mini.codes, code), dtype=torch.float64)
    assert 0 < len(other) <= len(gt)
    torch.testing.assert_close(other.translation, theirs.translation[:len(other)])
    assert (other.scale == obs[0].scale).all()  # a method's grasps carry their observation's scale


@pytest.mark.parametrize("methods,needle", [
    ("control:open-hand=0.1", "takes no =VALUE"),
    ("control:palm-ofset", "Did you mean control:palm-offset"),
    ("control:palm-offset=-0.05", "offset: expected metres in (0, 1], got -0.05"),
    ("control:palm-offset=far", "offset: expected a float, got 'far'"),
])
def test_bad_control_specs_are_usage_errors(methods, needle, tmp_path, capsys):
    rc = main(["run", "--dataset", "mini:test", "--methods", methods, "--max-objects", "1", "--workers", "1",
               "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1, err


def test_run_help_states_the_expected_outcome(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for name in ("control:palm-offset", "control:open-hand", "control:other-object"):
        assert name in text
    assert "0% held" in text


def test_the_canaries_hold_nothing_that_the_dataset_holds(tmp_path, capsys):
    """A real run: the judge holds the stored grasps and none of their near misses."""
    out = tmp_path / "run"
    rc = main(["run", "--dataset", "mini:test", "--objects", "proc-bowl-100", "--methods", "gt," + CONTROL_SPECS,
               "--grasps-per-object", "4", "--workers", "1", "--timing-objects", "0", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    rows = {r["method"]: r for r in csv.DictReader(Path(out / "summary.csv").open())}
    assert float(rows["gt"]["success_all"]) >= 75
    for label in ("control-palm-offset", "control-open-hand", "control-other-object"):
        assert int(rows[label]["n_grasps"]) == 4
        assert float(rows[label]["success_all"]) == 0, rows[label]


# ---------------------------------------------------------------------- one definition, two commands
def test_validate_judge_uses_the_same_controls(mini):
    from bench.controls import open_hand, palm_offset
    from bench.validate_judge import controls

    g = mini.grasps("proc-bowl-100", dtype=torch.float64)
    other = mini.grasps("proc-box-100", dtype=torch.float64)
    c = controls(g, other)
    assert torch.equal(c["palm_away"].translation, palm_offset(g).translation)
    assert torch.equal(c["open_hand"].joints, open_hand(g).joints)
    assert c["other_object"] is other and c["positive"] is g
    assert math.isclose(float((c["palm_away"].translation - g.translation).norm(dim=1).max()), 0.05)
