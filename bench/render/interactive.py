"""An interactive 3-D view of one method's grasps on one object: a static, self-contained
HTML page (``bench render RUN_DIR --interactive``) that works offline.

The page holds the object's mesh (at scale 1; drawn at each grasp's scale) and, per
grasp, the hand's visual mesh posed in the object frame (the same mesh the grid tiles
draw), its ``grasps.csv`` outcome label and colour (:func:`~bench.render.outcome.outcome_of`).
Vertices are stored as int16 multiples of :data:`QUANTUM` metres (0.05 mm: far below a
mesh's own resolution) and base64-encoded; the hand's faces are the same for every grasp
and are stored once. ``view3d.js`` draws it with plain WebGL (drag: orbit, wheel: zoom,
a grasp's button or the arrow keys: that grasp, "all": every grasp at the shown grasp's
scale). A hand beyond the stored range (a diverged method's) is listed but not drawn.

    path = interactive_page("runs/x", method="dgtr", code="proc-mug-101", out="mug.html")
"""
from __future__ import annotations

import base64
import html
import json
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from bench.render.grid import pick_grasps
from bench.render.outcome import outcome_of
from bench.render.painters import OBJECT_RGB, hex_rgb
from bench.render.run_folder import RunFolderView

__all__ = ["interactive_page", "QUANTUM"]

#: metres per int16 step of the stored vertices (range +-1.6 m)
QUANTUM = 5e-5
_RANGE = QUANTUM * np.iinfo(np.int16).max


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def _quantised(vertices: np.ndarray, *, what: str) -> str:
    q = np.round(np.asarray(vertices, np.float64) / QUANTUM)
    if np.abs(q).max(initial=0) > np.iinfo(np.int16).max:
        raise ValueError(f"{what}: a vertex is more than {_RANGE:.2f} m from the object's origin; the 3-D view "
                         "cannot store it")
    return _b64(q.astype("<i2").reshape(-1))


def page_data(run: RunFolderView, *, method: str, code: str, per_object: int = 16, indices=None) -> dict:
    """The page's data (module doc) for ``method`` on ``code``: the first ``per_object``
    grasps by index, or ``indices``."""
    from dgtr.hand.model import HandModel

    grasps, rows = run.grasps(method, code)
    if len(grasps) == 0:
        raise ValueError(f"{method} on {code}: no grasps in run {run.root}")
    mesh = run.load_object(code).mesh
    faces = np.asarray(mesh.faces)
    wide = len(mesh.vertices) > np.iinfo(np.uint16).max
    hand = HandModel(n_surface_points=16, dtype=torch.float64)
    valid = grasps.valid_mask().numpy()
    picked = pick_grasps(len(grasps), per_object=per_object, indices=indices)
    with torch.no_grad():
        poses = hand.all_body_poses(grasps[torch.as_tensor(picked)])  # every picked grasp's links at once
    hand_faces, out = None, []
    for k, i in enumerate(picked):
        label, colour = outcome_of(rows[i])
        entry = dict(index=int(rows[i].get("grasp_index", i)), label=label, css=colour,
                     colour=[c / 255 for c in hex_rgb(colour)], scale=float(f"{float(grasps.scale[i]):.6g}"),
                     vertices=None)
        if valid[i]:
            m = hand.visual_mesh(poses[k])  # object frame, metres
            if hand_faces is None:
                hand_faces = np.asarray(m.faces)
            try:
                entry["vertices"] = _quantised(m.vertices, what=f"{method} on {code}, grasp {i}")
            except ValueError:  # a hand metres away (a diverged method): listed, not drawn
                entry["label"] += f" (not drawn: more than {_RANGE:.2f} m away)"
        out.append(entry)
    if hand_faces is None:
        hand_faces = np.zeros((0, 3), np.int64)
    radius = float(np.linalg.norm(np.asarray(mesh.vertices), axis=1).max() * max(e["scale"] for e in out))
    return dict(method=method, code=code, run=str(run.root), quantum=QUANTUM, radius=max(radius, 0.05),
                object=dict(vertices=_quantised(mesh.vertices, what=f"object {code}"),
                            faces=_b64(faces.astype("<u4" if wide else "<u2").reshape(-1)), wide=bool(wide),
                            colour=list(OBJECT_RGB)),
                hand_faces=_b64(hand_faces.astype("<u2").reshape(-1)), grasps=out)


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font: 14px sans-serif; margin: 0; display: flex; flex-direction: column; height: 100vh; }}
header {{ padding: 8px 12px; }}
#view {{ flex: 1; width: 100%; min-height: 300px; cursor: grab; }}
#grasps button {{ margin: 2px; border: 3px solid; background: #fff; cursor: pointer; }}
</style></head>
<body data-webgl="" data-drawn="" data-triangles="0">
<header><b>{title}</b> &middot; <span id="status">loading</span><br>
<label><input type="checkbox" id="all"> all grasps</label> <span id="grasps"></span><br>
<small>drag: orbit &middot; wheel: zoom &middot; arrow keys: next grasp &middot; colours: the judge's outcome
(green held in all six directions, orange in some, red in none, purple stopped at the penetration gate,
grey invalid) &middot; from run {run}</small></header>
<canvas id="view"></canvas>
<script type="application/json" id="grasp-data">{data}</script>
<script>{script}</script>
</body></html>
"""


def interactive_page(run_dir, *, method: str, code: str, out, per_object: int = 16, indices=None) -> Path:
    """Write the page (module doc) for ``method`` on ``code`` of the run folder ``run_dir``
    to ``out``; returns its path."""
    run = run_dir if isinstance(run_dir, RunFolderView) else RunFolderView.open(Path(run_dir))
    data = page_data(run, method=method, code=code, per_object=per_object, indices=indices)
    script = resources.files("bench.render").joinpath("view3d.js").read_text()
    text = _PAGE.format(title=html.escape(f"{method} on {code}"), run=html.escape(str(run.root)),
                        data=json.dumps(data).replace("<", "\\u003c"), script=script)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return out
