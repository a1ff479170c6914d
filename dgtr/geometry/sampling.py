"""Point sampling: farthest-point sampling and area-weighted surface samples.

Two farthest-point kernels, one greedy rule: :func:`farthest_point_sample` is batched
torch (``(B, P, 3)`` on any device, first sample index 0; PointNet++'s centroids and the
methods' cloud reduction), :func:`farthest_point_sampling` is one float64 cloud on the CPU
with a seeded first index and a spatial cull (the datasets' observation clouds, 32k
surface points -> 4k). Their arithmetic differs in rounding, so each keeps the numbers of
the clouds and checkpoints made with it.
"""
from __future__ import annotations

import numpy as np
import torch
import trimesh

__all__ = ["farthest_point_sample", "farthest_point_sampling", "farthest_point_sampling_reference", "sample_surface"]


def farthest_point_sampling(points: torch.Tensor | np.ndarray, k: int, *, start: int | None = None,
                            seed: int = 0) -> torch.Tensor:
    """Indices ``(k,)`` of a greedy farthest-point subset of ``points (N, 3)``.

    Exactly the greedy algorithm of :func:`farthest_point_sampling_reference` (the same
    indices, bit for bit: the same float64 arithmetic and first-index tie-breaking), made
    cheaper by skipping work that cannot change the answer. The points are cut into
    spatial blocks of about :data:`_FPS_BLOCK` (sorted into slabs by x, then y, then z);
    each block keeps its bounding box and the largest of its points' current squared
    distances ``d``. A new sample ``c`` can lower a point's ``d`` only below that point's
    current value, so a block whose box is at least its own largest ``d`` away from ``c``
    is left alone. Early samples touch every block (the cost of the plain loop); once
    the samples are dense only the blocks near each new one are updated, so for 4,096 of
    32,768 surface points it runs about 5x faster. Small inputs (under 4 blocks) use the
    plain loop. ``start`` is the first index (default: drawn from ``seed``).
    """
    p, n, start = _fps_args(points, k, start, seed)
    if n < 4 * _FPS_BLOCK:
        return farthest_point_sampling_reference(p, k, start=start)
    x, y, z = (np.ascontiguousarray(p[:, i]) for i in range(3))
    blocks = _spatial_blocks(p, _FPS_BLOCK)  # (nb, S) original indices, each row ascending, padded
    X, Y, Z = x[blocks], y[blocks], z[blocks]  # (nb, S)
    lo = np.stack([X.min(1), Y.min(1), Z.min(1)], 1)  # (nb, 3)
    hi = np.stack([X.max(1), Y.max(1), Z.max(1)], 1)
    # the reference's first distances: ((dx^2 + dy^2) + dz^2), left to right
    D = (X - x[start]) ** 2 + (Y - y[start]) ** 2 + (Z - z[start]) ** 2  # (nb, S)
    bm = D.max(1)  # (nb,) each block's largest d
    idx = np.empty(k, dtype=np.int64)
    idx[0] = start
    zero = np.zeros((1, 3))
    for i in range(1, k):
        m = bm.max()
        cand = np.flatnonzero(bm == m)
        # the first original index at the maximum, as np.argmax over all points gives
        j = min(int(blocks[b, int(D[b].argmax())]) for b in cand) if len(cand) > 1 \
            else int(blocks[cand[0], int(D[cand[0]].argmax())])
        idx[i] = j
        c = p[j]
        gap = np.maximum(np.maximum(lo - c, c - hi), zero)  # (nb, 3) box-to-point per axis
        sel = np.flatnonzero((gap * gap).sum(1) < bm)  # only these blocks can change
        if len(sel) == 0:
            continue
        # the reference's update: dx^2 + (dy^2 + dz^2)
        t = (X[sel] - x[j]) ** 2
        t += (Y[sel] - y[j]) ** 2 + (Z[sel] - z[j]) ** 2
        Ds = np.minimum(D[sel], t)
        D[sel] = Ds
        bm[sel] = Ds.max(1)
    return torch.from_numpy(idx)


#: points per block of :func:`farthest_point_sampling`'s spatial cull
_FPS_BLOCK = 128


def _fps_args(points, k: int, start: int | None, seed: int) -> tuple[np.ndarray, int, int]:
    p = points.detach().cpu().double().numpy() if isinstance(points, torch.Tensor) else np.asarray(points, float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points: expected shape (N, 3), got {p.shape}")
    n = p.shape[0]
    if not 0 < k <= n:
        raise ValueError(f"k: need 0 < k <= {n} points, got {k}")
    if start is None:
        start = int(np.random.default_rng(seed).integers(n))
    if not 0 <= start < n:
        raise ValueError(f"start: expected an index in [0, {n}), got {start}")
    return p, n, int(start)


def _spatial_blocks(p: np.ndarray, size: int) -> np.ndarray:
    """``(nb, size)`` indices of ``p (N, 3)`` in spatially compact blocks (slabs by x, then
    y, then z, each cut into equal counts); each row ascending, short rows padded with
    their own first index (a duplicate changes neither a distance nor an argmax)."""
    n = len(p)
    nb = -(-n // size)
    per = max(1, round(nb ** (1 / 3)))
    groups = [np.arange(n)]
    for axis, parts in ((0, per), (1, per), (2, -(-nb // (per * per)))):
        nxt = []
        for g in groups:
            order = g[np.argsort(p[g, axis], kind="stable")]
            nxt.extend(np.array_split(order, min(parts, len(order))))
        groups = nxt
    rows = []
    for g in groups:
        g = np.sort(g)
        for s in range(0, len(g), size):
            r = g[s:s + size]
            rows.append(np.concatenate([r, np.full(size - len(r), r[0])]))
    return np.stack(rows)


def farthest_point_sampling_reference(points: torch.Tensor | np.ndarray, k: int, *, start: int | None = None,
                                      seed: int = 0) -> torch.Tensor:
    """The plain greedy loop: ``k`` sequential steps, each vectorised over all points
    (numpy on three contiguous coordinate arrays, ~10x faster than the same loop in
    torch). :func:`farthest_point_sampling` returns the same indices."""
    p, n, start = _fps_args(points, k, start, seed)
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


def farthest_point_sample(xyz: torch.Tensor, n: int) -> torch.Tensor:
    """Greedy farthest point sampling, deterministic: the first sample is index 0, each next
    one is the point farthest (Euclidean) from those chosen so far (ties: the lowest index).

    Args:
        xyz: ``(B, P, 3)``.
        n: samples per cloud, ``1 <= n <= P``.
    Returns:
        ``(B, n)`` long indices into ``P``, distinct unless a cloud has fewer than ``n``
        distinct points.
    """
    if xyz.ndim != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"xyz: expected shape (B, P, 3), got {tuple(xyz.shape)}")
    B, P, _ = xyz.shape
    if not 1 <= n <= P:
        raise ValueError(f"farthest_point_sample: n = {n} samples from clouds of P = {P} points")
    with torch.no_grad():
        coords = xyz.detach().transpose(1, 2).contiguous()  # (B, 3, P): each coordinate contiguous
        rows = torch.arange(B, device=xyz.device)
        idx = torch.zeros(B, n, dtype=torch.long, device=xyz.device)
        nearest = torch.full((B, P), float("inf"), dtype=xyz.dtype, device=xyz.device)  # (B, P) sq. distance to the set
        d = torch.empty_like(nearest)  # (B, P) scratch
        diff = torch.empty_like(coords)  # (B, 3, P) scratch: no allocation per step
        last = coords[:, :, 0:1]  # (B, 3, 1)
        for i in range(1, n):
            torch.sub(coords, last, out=diff).square_()
            torch.sum(diff, dim=1, out=d)  # (B, P) squared distance to the last sample
            torch.minimum(nearest, d, out=nearest)
            nxt = nearest.argmax(dim=1)  # (B,)
            idx[:, i] = nxt
            last = coords[rows, :, nxt].unsqueeze(-1)  # (B, 3, 1)
    return idx
