"""``bench render``: tile labels from grasps.csv, both painters, the GL fallback, rollouts, CLI errors.

Everything reads the committed run folder results/reference/ci (3 mini objects, 9 methods)."""
from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

if "mujoco" not in sys.modules and "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"  # headless: what `bench render` does

from bench.render import backends, outcome_of, render_grid, select_backend  # noqa: E402
from bench.render.outcome import COLOURS  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CI = REPO / "results" / "reference" / "ci"
MUG = "proc-mug-101"


def _rows(method: str, code: str | None = None) -> list[dict]:
    """``method``'s rows of the CI run's grasps.csv, on object ``code`` (``None``: every object)."""
    with open(CI / "grasps.csv", newline="") as f:
        return [r for r in csv.DictReader(f) if r["method"] == method and code in (None, r["object"])]


def _hand_object_pixels(image: np.ndarray) -> tuple[float, float]:
    """Fractions of pixels that are hand-coloured (tan: red >> blue) and object-coloured (blue >> red)."""
    rgb = image.astype(int)
    return float((rgb[..., 0] - rgb[..., 2] > 25).mean()), float((rgb[..., 2] - rgb[..., 0] > 25).mean())


def _first(rows: list[dict], **want) -> dict:
    """The first row whose columns have the ``want`` values (the reference is remade when
    the shipped methods change, so rows are picked by what they hold, not by index)."""
    return next(r for r in rows if all(r[k] == v for k, v in want.items()))


def _gated_index(method: str, code: str) -> int:
    return int(_first(_rows(method, code), reason="penetration")["grasp_index"])


def test_outcome_labels_and_colours_follow_grasps_csv():
    rows = _rows("dgtr", MUG)
    none = {f"held_{d}": "0" for d in ("+x", "-x", "+y", "-y", "+z", "-z")}
    held = _first(rows, success_all="1")
    assert outcome_of(held) == ("held 6/6", COLOURS["held"])  # held in all six
    assert outcome_of(_first(rows, reason="penetration")) == ("penetration gate", COLOURS["penetration"])
    slipped = _first(_rows("dgtr"), reason="slipped", **none)  # any object: the mug may have none
    assert outcome_of(slipped) == ("held 0/6, slipped in all 6", COLOURS["none"])
    partial = dict(held, **{"held_-z": "0", "held_+x": "0", "success_all": "0", "reason": "slipped"})
    assert outcome_of(partial) == ("held 4/6, slipped +x \u2212z", COLOURS["some"])
    assert outcome_of(dict(held, reason="invalid_input", **{f"held_{d}": "0" for d in ("+x", "-x", "+y", "-y",
                                                                                          "+z", "-z")})) \
        == ("invalid input", COLOURS["invalid_input"])
    # every row of the run gets the category its columns say
    with open(CI / "grasps.csv", newline="") as f:
        for r in csv.DictReader(f):
            label, colour = outcome_of(r)
            n = sum(r[f"held_{d}"] == "1" for d in ("+x", "-x", "+y", "-y", "+z", "-z"))
            if r["reason"] == "penetration":
                assert colour == COLOURS["penetration"]
            else:
                assert label.startswith(f"held {n}/6") and colour == COLOURS["held" if n == 6 else "some" if n else "none"]


def _backends() -> list:
    return ["matplotlib", pytest.param("mujoco", marks=pytest.mark.skipif(
        backends.mujoco_gl_error() is not None, reason=f"MuJoCo cannot render here: {backends.mujoco_gl_error()}"))]


@pytest.mark.parametrize("backend", _backends())
def test_each_backend_draws_hand_on_object_at_the_asked_size(backend):
    import torch

    from bench.render.grid import grasp_camera
    from bench.render.run_folder import RunFolderView
    from dgtr.hand.model import HandModel

    run = RunFolderView.open(CI)
    grasps, _ = run.grasps("gt", MUG)
    obj, g = run.load_object(MUG), grasps[0:1]
    painter = backends.make_painter(backend, obj=obj, scale=float(g.scale[0]), protocol=run.protocol, size=64)
    camera, T_palm_obj = grasp_camera(HandModel(n_surface_points=128, dtype=torch.float64), obj, g)
    image = painter.draw(g.joints[0].numpy(), T_palm_obj, camera)
    painter.close()
    assert image.shape == (64, 64, 3) and image.dtype == np.uint8
    assert image.std() > 20
    hand, objp = _hand_object_pixels(image)
    assert hand > 0.03 and objp > 0.01, (hand, objp)   # both drawn, in their own colours, off the background
    grid = render_grid(CI, method="gt", code=MUG, per_object=2, size=64, backend=backend)
    border, band, gap, title = 2, 12, 4, 14
    assert grid.shape == (title + gap + 64 + 2 * border + band + gap, 2 * (64 + 2 * border) + 3 * gap, 3)
    # tile 0 (held 6/6) is framed in green
    assert tuple(grid[title + gap, gap + 1]) == (0x1a, 0x98, 0x50)


def test_auto_falls_back_to_matplotlib_without_gl(monkeypatch):
    monkeypatch.setattr(backends, "mujoco_gl_error", lambda: "no GL here")
    assert select_backend("auto") == "matplotlib"
    with pytest.raises(ValueError, match="backend mujoco: MuJoCo cannot render here"):
        select_backend("mujoco")
    with pytest.raises(ValueError, match="backend 'vulkan'"):
        select_backend("vulkan")
    # and for real: a process where MuJoCo's GL is switched off
    code = "from bench.render import select_backend; print(select_backend('auto'))"
    out = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, MUJOCO_GL="disable", PYTHONPATH=str(REPO)),
                         capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip().splitlines()[-1] == "matplotlib"


@pytest.mark.parametrize("backend", _backends())
def test_rollout_of_a_slipping_grasp_has_six_changing_directions(tmp_path, backend):
    from bench.render.rollout import render_rollout

    none = {f"held_{d}": "0" for d in ("+x", "-x", "+y", "-y", "+z", "-z")}
    row = _first(_rows("dgtr"), reason="slipped", **none)  # any object: the mug may have none
    r = render_rollout(CI, method="dgtr", code=row["object"], grasp=int(row["grasp_index"]), size=48, frames=3,
                       backend=backend)
    assert r.images.shape == (3, 6, 48, 48, 3)
    assert not r.held.any() and r.matches_run            # the run's outcome: slipped in all six
    assert set(r.reason) == {"slipped"}
    moved = np.abs(r.images[-1].astype(int) - r.images[0].astype(int)).mean(axis=(1, 2, 3))  # (6,)
    assert (moved > 0.5).all(), moved                     # every direction's last frame differs from its first
    assert len(r.frames) == 3 and r.strip.shape[1] > r.strip.shape[0] / 2
    png, gif = r.save(tmp_path)
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == 3
    assert png.stat().st_size > 1000


def test_cli_refuses_unknown_method_object_and_unsimulated_grasp(capsys):
    from bench.cli import main

    assert main(["render", str(CI), "--methods", "nope"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and "dgtr" in err and "Traceback" not in err
    assert main(["render", str(CI), "--objects", "proc-nothing"]) == 2
    assert MUG in capsys.readouterr().err
    assert main(["render", str(CI), "--rollout", "--method", "nope", "--object", MUG, "--grasp", "0"]) == 2
    assert main(["render", str(CI), "--rollout", "--method", "dgtr", "--object", MUG, "--grasp",
                 str(_gated_index("dgtr", MUG))]) == 2
    assert "penetration gate" in capsys.readouterr().err
    assert main(["render", str(CI / "missing")]) == 1


def test_run_folder_falls_back_to_the_bundled_mini_dataset(tmp_path):
    from bench.render.run_folder import RunFolderView
    from dgtr.data.mini import mini_root

    run_dir = tmp_path / "run"
    shutil.copytree(CI / "predictions" / "gt", run_dir / "predictions" / "gt")
    shutil.copy(CI / "grasps.csv", run_dir / "grasps.csv")
    manifest = json.loads((CI / "manifest.json").read_text())
    manifest["dataset_root"] = str(tmp_path / "elsewhere" / "mini")
    (run_dir / "manifest.json").write_text(json.dumps(manifest))
    run = RunFolderView.open(run_dir)
    assert Path(run.dataset.root).resolve() == Path(mini_root()).resolve()
    assert run.load_object(MUG).name


def test_interactive_page_holds_the_posed_hands_and_draws_in_a_browser(tmp_path, headless_browser):
    """``bench render --interactive``: the page's hands are the visual meshes at each grasp's
    pose (to the stored quantum), labelled as the grid tiles are; a real browser draws them."""
    import base64
    import re

    import torch

    from bench.render.interactive import QUANTUM, interactive_page
    from bench.render.run_folder import RunFolderView
    from dgtr.hand.model import HandModel

    run = RunFolderView.open(CI)
    page = interactive_page(run, method="dgtr", code=MUG, per_object=3, out=tmp_path / "mug.html")
    text = page.read_text()
    data = json.loads(re.search(r'<script type="application/json" id="grasp-data">(.*?)</script>', text,
                                re.S).group(1))
    grasps, rows = run.grasps("dgtr", MUG)
    assert [g["index"] for g in data["grasps"]] == [0, 1, 2]
    assert [g["label"] for g in data["grasps"]] == [outcome_of(r)[0] for r in rows[:3]]
    hand = HandModel(n_surface_points=16, dtype=torch.float64)
    with torch.no_grad():
        want = hand.visual_mesh(hand.all_body_poses(grasps[1:2])[0])
    got = np.frombuffer(base64.b64decode(data["grasps"][1]["vertices"]), "<i2").reshape(-1, 3) * QUANTUM
    assert np.abs(got - np.asarray(want.vertices)).max() <= QUANTUM / 2 + 1e-9
    faces = np.frombuffer(base64.b64decode(data["hand_faces"]), "<u2").reshape(-1, 3)
    assert np.array_equal(faces, np.asarray(want.faces))
    obj = run.load_object(MUG).mesh
    assert len(base64.b64decode(data["object"]["vertices"])) == 6 * len(obj.vertices)

    exe, flags = headless_browser
    dom = subprocess.run([exe, *flags, "--dump-dom", page.as_uri()], capture_output=True, text=True,
                         timeout=120).stdout
    body = re.search(r"<body[^>]*>", dom).group(0)
    assert 'data-webgl="yes"' in body and 'data-drawn="yes"' in body
    assert int(re.search(r'data-triangles="(\d+)"', body).group(1)) == len(obj.faces) + len(faces)
    dom = subprocess.run([exe, *flags, "--dump-dom", page.as_uri() + "#all"], capture_output=True, text=True,
                         timeout=120).stdout  # every grasp at the first one's scale
    same = sum(g["scale"] == data["grasps"][0]["scale"] and g["vertices"] is not None for g in data["grasps"])
    body = re.search(r"<body[^>]*>", dom).group(0)
    assert int(re.search(r'data-triangles="(\d+)"', body).group(1)) == len(obj.faces) + same * len(faces)
    shot = tmp_path / "shot.png"
    subprocess.run([exe, *flags, "--window-size=800,600", f"--screenshot={shot}", page.as_uri()],
                   capture_output=True, timeout=120)
    from PIL import Image

    a = np.asarray(Image.open(shot).convert("RGB"), dtype=np.float64)[200:]  # below the header: the canvas
    assert a.shape[1] == 800 and a.std() > 10  # the meshes were painted, not a blank canvas


def test_interactive_page_lists_a_hand_too_far_to_store(tmp_path):
    """A diverged method's hand metres away once aborted the whole command."""
    import re
    import shutil

    from bench.render.interactive import interactive_page

    run = tmp_path / "run"
    (run / "predictions" / "dgtr").mkdir(parents=True)
    for name in ("manifest.json", "grasps.csv"):
        shutil.copy(CI / name, run / name)
    with np.load(CI / "predictions" / "dgtr" / f"{MUG}.npz") as z:
        arrays = dict(z)
    arrays["translation"][1] = [2.0, 0.0, 0.0]  # m
    np.savez(run / "predictions" / "dgtr" / f"{MUG}.npz", **arrays)
    text = interactive_page(run, method="dgtr", code=MUG, per_object=3, out=tmp_path / "p.html").read_text()
    data = json.loads(re.search(r'id="grasp-data">(.*?)</script>', text, re.S).group(1))
    assert [g["vertices"] is None for g in data["grasps"]] == [False, True, False]
    assert "not drawn" in data["grasps"][1]["label"]
