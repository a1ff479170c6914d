"""Point sampling: farthest-point sampling and area-weighted surface samples."""
from __future__ import annotations

import numpy as np
import torch
import trimesh

__all__ = ["farthest_point_sampling", "sample_surface"]


def farthest_point_sampling(points: torch.Tensor, k: int, *, start: int | None = None,
                            seed: int = 0) -> torch.Tensor:
    """Indices ``(k,)`` of a greedy farthest-point subset of ``points (N, 3)``.

    Vectorised over points; ``k`` sequential steps. ``start`` is the first index
    (default: drawn from ``seed``).
    """
    n = points.shape[0]
    if not 0 < k <= n:
        raise ValueError(f"k: need 0 < k <= {n} points, got {k}")
    if start is None:
        start = int(torch.randint(n, (1,), generator=torch.Generator().manual_seed(seed)))
    idx = torch.empty(k, dtype=torch.long)
    idx[0] = start
    d = ((points - points[start]) ** 2).sum(-1)  # (N,)
    for i in range(1, k):
        nxt = int(torch.argmax(d))
        idx[i] = nxt
        d = torch.minimum(d, ((points - points[nxt]) ** 2).sum(-1))
    return idx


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
