"""One picture per (method, object) of a finished run: single grasps, one per tile.

    image = render_grid("results/reference/ci", method="dgtr", code="proc-mug-101",
                        per_object=8, size=256)        # (H, W, 3) uint8

Each tile shows the hand's visual mesh on the object (the grasp as the method predicted
it, joints unclamped), seen from :func:`bench.render.view.choose_view`'s camera, framed
and labelled by the judge's outcome from ``grasps.csv`` (:func:`bench.render.outcome.outcome_of`).
A grasp the judge refused as invalid input gets an empty tile.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from bench.render.backends import make_painter, select_backend
from bench.render.layout import label_tile, sheet_of
from bench.render.outcome import outcome_of
from bench.render.painters import BACKGROUND_RGB
from bench.render.run_folder import RunFolderView
from bench.render.view import choose_view

__all__ = ["render_grid", "grasp_camera", "pick_grasps", "HAND_VIEW_POINTS", "OBJECT_VIEW_POINTS"]

HAND_VIEW_POINTS, OBJECT_VIEW_POINTS = 512, 1024


def pick_grasps(n: int, *, per_object: int, indices=None) -> list[int]:
    """The grasp indices a grid shows: ``indices`` (checked against ``n``), else the first ``per_object``."""
    if indices is None:
        if per_object < 1:
            raise ValueError(f"per_object: expected >= 1, got {per_object}")
        return list(range(min(n, per_object)))
    bad = [i for i in indices if not 0 <= int(i) < n]
    if bad:
        raise ValueError(f"indices: {bad} out of range; this object has grasps 0..{n - 1}")
    return [int(i) for i in indices]


def grasp_camera(hand, obj, grasp) -> "tuple":
    """``(camera in the palm frame, T_palm_obj (4, 4))`` for one grasp (a ``GraspBatch`` of 1)."""
    scale = float(grasp.scale[0])
    with torch.no_grad():
        hand_pts = hand.surface_points(hand.link_poses(grasp.to(dtype=hand.dtype)))[0].double().numpy()
    obj_pts = obj.surface_points(OBJECT_VIEW_POINTS, scale=scale)[0].double().numpy()
    T_obj_palm = grasp.T_obj_palm[0].double().numpy()
    T_palm_obj = np.linalg.inv(T_obj_palm)
    return choose_view(hand_pts, obj_pts).transformed(T_palm_obj), T_palm_obj


def render_grid(run_dir, *, method: str, code: str, per_object: int = 8, size: int = 256,
                backend: str = "auto", indices=None, columns: int = 4, log=None) -> np.ndarray:
    """The grid of ``method``'s grasps on ``code`` in the run folder ``run_dir`` ->
    ``(H, W, 3)`` uint8 (module doc). ``per_object``: how many, the first by index, or
    the grasp ``indices`` given; ``size``: tile pixels; ``backend``: ``"auto"``,
    ``"mujoco"`` or ``"matplotlib"`` (:func:`select_backend`); ``log(line)``: progress."""
    from dgtr.hand.model import HandModel

    if size < 16:
        raise ValueError(f"size: expected >= 16 pixels, got {size}")
    chosen = select_backend(backend)
    run = run_dir if isinstance(run_dir, RunFolderView) else RunFolderView.open(Path(run_dir))
    grasps, rows = run.grasps(method, code)
    if len(grasps) == 0:
        raise ValueError(f"{method} on {code}: no grasps in run {run.root}")
    obj = run.load_object(code)
    hand = HandModel(n_surface_points=HAND_VIEW_POINTS, dtype=torch.float64)
    valid = grasps.valid_mask().numpy()
    painters: dict[float, object] = {}
    tiles = []
    try:
        for i in pick_grasps(len(grasps), per_object=per_object, indices=indices):
            label, colour = outcome_of(rows[i])
            image = np.full((size, size, 3), np.round(np.array(BACKGROUND_RGB) * 255), np.uint8)
            if valid[i]:
                g = grasps[i:i + 1]
                scale = float(g.scale[0])
                if scale not in painters:
                    painters[scale] = make_painter(chosen, obj=obj, scale=scale, protocol=run.protocol, size=size)
                camera, T_palm_obj = grasp_camera(hand, obj, g)
                image = painters[scale].draw(g.joints[0].numpy(), T_palm_obj, camera)
            tiles.append(label_tile(image, text=f"#{i}  {label}", colour=colour))
            if log:
                log(f"{method} on {code}: grasp {i}: {label}")
    finally:
        for p in painters.values():
            p.close()
    return sheet_of(tiles, columns=columns, title=f"{method} on {code} ({chosen})")
