"""Point sampling: farthest-point sampling and area-weighted surface samples."""
from __future__ import annotations

import numpy as np
import torch
import trimesh

__all__ = ["farthest_point_sampling", "sample_surface"]


def farthest_point_sampling(points: torch.Tensor | np.ndarray, k: int, *, start: int | None = None,
                            seed: int = 0) -> torch.Tensor:
    """Indices ``(k,)`` of a greedy farthest-point subset of ``points (N, 3)``.

    ``k`` sequential steps, each vectorised over the points. Runs in numpy on the
    coordinates stored as three contiguous arrays: for the sizes used here (N ~ 32k)
    that is ~10x faster than the same loop in torch, whose per-op dispatch dominates.
    ``start`` is the first index (default: drawn from ``seed``).
    """
    p = points.detach().cpu().double().numpy() if isinstance(points, torch.Tensor) else np.asarray(points, float)
    n = p.shape[0]
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points: expected shape (N, 3), got {p.shape}")
    if not 0 < k <= n:
        raise ValueError(f"k: need 0 < k <= {n} points, got {k}")
    if start is None:
        start = int(np.random.default_rng(seed).integers(n))
    x, y, z = (np.ascontiguousarray(p[:, i]) for i in range(3))
    idx = np.empty(k, dtype=np.int64)
    idx[0] = start
    d = (x - x[start]) ** 2 + (y - y[start]) ** 2 + (z - z[start]) ** 2
    tmp = np.empty_like(d)
    for i in range(1, k):
        j = int(d.argmax())
        idx[i] = j
        np.subtract(x, x[j], out=tmp)
        np.square(tmp, out=tmp)
        d2 = (y - y[j]) ** 2
        d2 += (z - z[j]) ** 2
        tmp += d2
        np.minimum(d, tmp, out=d)
    return torch.from_numpy(idx)


def sample_surface(mesh: trimesh.Trimesh, n: int, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points uniform by area on ``mesh``: ``(points (n,3), face_index (n,))``, deterministic."""
    rng = np.random.default_rng(seed)
    tri = mesh.triangles  # (F, 3, 3)
    area = mesh.area_faces
    face = rng.choice(len(area), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    t = tri[face]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    return pts, face
