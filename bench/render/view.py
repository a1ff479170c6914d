"""Where the camera looks from: one view per grasp that shows both the hand and the object.

    cam = choose_view(hand_points, object_points)        # object frame
    cam_palm = cam.transformed(T_palm_obj)              # the same view in the palm frame

:func:`choose_view` tries :data:`N_CANDIDATES` directions around the scene (elevation
between :data:`ELEVATION_DEG`, measured from the object's z axis), splats the hand's and
the object's surface points into a coarse depth buffer for each, and keeps the one that
sees the most hand *and* object cells, with a bonus for visible contact (hand points
within :data:`CONTACT_M` of the object). The camera then frames the bounding sphere of
both with a ``fovy`` of :data:`FOVY_DEG` (MuJoCo's default), the same in every backend.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["Camera", "choose_view", "FOVY_DEG", "N_CANDIDATES", "ELEVATION_DEG", "CONTACT_M"]

FOVY_DEG = 45.0
N_CANDIDATES = 64
ELEVATION_DEG = (-25.0, 70.0)
CONTACT_M = 0.01
_GRID = 40


@dataclasses.dataclass(frozen=True)
class Camera:
    """A perspective camera: ``eye (3,)``, ``target (3,)``, ``up (3,)`` in one frame, ``fovy`` degrees."""

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fovy: float = FOVY_DEG

    @property
    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(right, true up, forward)``, unit vectors."""
        f = self.target - self.eye
        f = f / np.linalg.norm(f)
        r = np.cross(f, self.up)
        r = r / np.linalg.norm(r)
        return r, np.cross(r, f), f

    def transformed(self, T_new_old: np.ndarray) -> "Camera":
        """The camera in another frame, ``T_new_old (4, 4)``: ``p_new = T_new_old @ p_old``."""
        R, t = T_new_old[:3, :3], T_new_old[:3, 3]
        return Camera(R @ self.eye + t, R @ self.target + t, R @ self.up, self.fovy)

    def zoomed(self, factor: float) -> "Camera":
        """The same view from ``factor`` times the distance."""
        return Camera(self.target + factor * (self.eye - self.target), self.target, self.up, self.fovy)


def _candidates(n: int, up: np.ndarray) -> np.ndarray:
    """``(n', 3)`` unit directions (target -> eye) on a Fibonacci sphere, elevation-limited."""
    i = np.arange(4 * n) + 0.5
    z = 1 - 2 * i / (4 * n)
    phi = math.pi * (1 + 5 ** 0.5) * i
    d = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
    # rotate so the sphere's z is `up`, then keep the elevation band
    a = np.array([1.0, 0, 0]) if abs(up[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(up, a)
    x /= np.linalg.norm(x)
    y = np.cross(up, x)
    d = d[:, :1] * x + d[:, 1:2] * y + d[:, 2:] * up
    el = np.degrees(np.arcsin(np.clip(d @ up, -1, 1)))
    keep = (el >= ELEVATION_DEG[0]) & (el <= ELEVATION_DEG[1])
    return d[keep][:: max(1, keep.sum() // n)]


def _visible_cells(points: np.ndarray, labels: np.ndarray, direction: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Front-most label per cell of a ``_GRID`` x ``_GRID`` orthographic splat seen from
    ``direction``; ``(_GRID**2,)`` with -1 for an empty cell."""
    r = np.cross(-direction, up)
    if np.linalg.norm(r) < 1e-6:
        r = np.cross(-direction, np.array([0, 1.0, 0]) if abs(up[1]) < 0.9 else np.array([1.0, 0, 0]))
    r /= np.linalg.norm(r)
    u = np.cross(r, -direction)
    xy = np.stack([points @ r, points @ u], 1)
    lo, span = xy.min(0), max(float(np.ptp(xy, 0).max()), 1e-9)
    cell = np.clip(((xy - lo) / span * (_GRID - 1)).round().astype(int), 0, _GRID - 1)
    flat = cell[:, 0] * _GRID + cell[:, 1]
    depth = points @ direction  # larger = nearer the eye
    order = np.argsort(depth)  # far first; later writes win
    out = np.full(_GRID * _GRID, -1)
    out[flat[order]] = labels[order]
    return out


def choose_view(hand_points: np.ndarray, object_points: np.ndarray, *, up=(0.0, 0.0, 1.0),
                margin: float = 1.08) -> Camera:
    """The best of the candidate views (module doc) of ``hand_points (H, 3)`` and
    ``object_points (O, 3)``, both in one frame (the object's; ``up`` is its up axis)."""
    hand_points, object_points = np.asarray(hand_points, float), np.asarray(object_points, float)
    if hand_points.ndim != 2 or hand_points.shape[1] != 3 or object_points.ndim != 2 or object_points.shape[1] != 3:
        raise ValueError(f"hand_points, object_points: expected (N, 3) arrays, got {hand_points.shape}, "
                         f"{object_points.shape}")
    up = np.asarray(up, float) / np.linalg.norm(up)
    d2 = ((hand_points[:, None, :] - object_points[None, ::4, :]) ** 2).sum(-1).min(1)
    contact = d2 < CONTACT_M ** 2
    pts = np.concatenate([hand_points, object_points])
    labels = np.concatenate([np.where(contact, 2, 1), np.zeros(len(object_points), int)])
    best, best_dir = -1.0, None
    for d in _candidates(N_CANDIDATES, up):
        cells = _visible_cells(pts, labels, d, up)
        n_obj, n_hand, n_contact = (cells == 0).sum(), (cells >= 1).sum(), (cells == 2).sum()
        score = math.sqrt(n_obj * n_hand) * (1.0 + n_contact / max(1, contact.sum()))
        if score > best:
            best, best_dir = score, d
    centre = (pts.min(0) + pts.max(0)) / 2
    radius = float(np.linalg.norm(pts - centre, axis=1).max())
    dist = margin * radius / math.sin(math.radians(FOVY_DEG) / 2)
    cam_up = up if abs(float(best_dir @ up)) < 0.95 else np.cross(best_dir, np.cross(up, best_dir))
    return Camera(centre + dist * best_dir, centre, cam_up / np.linalg.norm(cam_up))
