"""``ObjectModel``: a rigid object as a union of convex pieces, with exact batched queries.

The object *is* the union of its convex pieces, the same solid the physics scene
collides with. All geometry is stored for the normalised mesh; a query at scale ``s``
evaluates ``s * f(p / s)``.

Exact queries on the union:

- inside test: a point is inside iff it is inside some piece (half-space test on each
  piece's hull faces);
- distance: the union's boundary is computed once with manifold3d (boolean union of
  the pieces), and the distance is the exact point-to-triangle distance to it. The
  nearest triangle is found without gradients by a two-level search (clusters of
  triangles with bounding spheres, the nearest few clusters by lower bound, verified
  against the next bound, brute force for the rare unverified point), then the closest
  point is recomputed on that triangle with gradients.

Signed distance is **positive inside**; normals point outward.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import trimesh

from dgtr.geometry.sampling import farthest_point_sampling, sample_surface
from dgtr.objects.convex import coacd_pieces, split_decomposed
from dgtr.objects.mesh import MeshError, load_mesh, normalize_dexgraspnet

__all__ = ["ObjectModel", "closest_point_on_triangle", "union_of_pieces"]

_LEAF = 32  # triangles per cluster
_NEAREST_CLUSTERS = 6
_CHUNK = 16384


def union_of_pieces(pieces: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Boundary of the union of convex pieces (manifold3d boolean union)."""
    import manifold3d as mf

    solids = [mf.Manifold(mf.Mesh(np.asarray(p.vertices, np.float32), np.asarray(p.faces, np.uint32)))
              for p in pieces]
    out = mf.Manifold.batch_boolean(solids, mf.OpType.Add).to_mesh()
    mesh = trimesh.Trimesh(np.asarray(out.vert_properties[:, :3], np.float64),
                           np.asarray(out.tri_verts, np.int64), process=True)
    if len(mesh.faces) == 0:
        raise MeshError("union of convex pieces is empty")
    return mesh


def closest_point_on_triangle(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """Closest point to ``p`` on triangle ``abc``; all ``(..., 3)``, broadcasting.

    Region test of Ericson, *Real-Time Collision Detection*, 5.1.5, vectorised: each
    Voronoi region's answer is computed and selected by masks (vertex regions first).
    """
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    def safe(x):
        return torch.where(x.abs() < 1e-30, torch.full_like(x, 1e-30), x)

    denom = safe(va + vb + vc)
    v, w = vb / denom, vc / denom
    out = a + ab * v[..., None] + ac * w[..., None]  # face region
    # edge BC
    w_bc = (d4 - d3) / safe((d4 - d3) + (d5 - d6))
    m = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    out = torch.where(m[..., None], b + (c - b) * w_bc[..., None], out)
    # edge AC
    w_ac = d2 / safe(d2 - d6)
    m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out = torch.where(m[..., None], a + ac * w_ac[..., None], out)
    # vertex C
    m = (d6 >= 0) & (d5 <= d6)
    out = torch.where(m[..., None], c.expand_as(out), out)
    # edge AB
    v_ab = d1 / safe(d1 - d3)
    m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out = torch.where(m[..., None], a + ab * v_ab[..., None], out)
    # vertex B
    m = (d3 >= 0) & (d4 <= d3)
    out = torch.where(m[..., None], b.expand_as(out), out)
    # vertex A
    m = (d1 <= 0) & (d2 <= 0)
    out = torch.where(m[..., None], a.expand_as(out), out)
    return out


def _clusters(tri: np.ndarray, leaf: int) -> list[np.ndarray]:
    """Split triangle indices by the median of centroids along the longest axis."""
    cen = tri.mean(axis=1)
    out, stack = [], [np.arange(len(tri))]
    while stack:
        idx = stack.pop()
        if len(idx) <= leaf:
            out.append(idx)
            continue
        c = cen[idx]
        axis = int(np.argmax(c.max(0) - c.min(0)))
        order = idx[np.argsort(c[:, axis], kind="stable")]
        half = len(order) // 2
        stack += [order[:half], order[half:]]
    return out


class ObjectModel:
    """A rigid object, normalised frame, as a union of convex pieces (see module doc).

    Args:
        pieces: convex pieces of the normalised object (each a closed convex mesh).
        name: object code, used in messages.
        device, dtype: where query tensors live.
    """

    def __init__(self, pieces: list[trimesh.Trimesh], *, name: str = "object",
                 device: torch.device | str | None = None, dtype: torch.dtype = torch.float32):
        if not pieces:
            raise MeshError(f"{name}: no convex pieces")
        self.name = name
        self.pieces = pieces
        self.mesh = union_of_pieces(pieces)
        tri = self.mesh.triangles  # (T, 3, 3)
        groups = _clusters(tri, _LEAF)
        padded = np.stack([np.concatenate([g, np.full(_LEAF - len(g), g[0])]) for g in groups])  # (C, S)
        ctri = tri[padded]  # (C, S, 3, 3)
        verts = ctri.reshape(len(groups), -1, 3)
        centre = (verts.max(1) + verts.min(1)) / 2
        radius = np.linalg.norm(verts - centre[:, None], axis=-1).max(1)
        # piece half-spaces, padded with always-satisfied planes (0.p - 1 <= 0)
        planes = []
        for p in pieces:
            n = p.face_normals
            planes.append(np.concatenate([n, -(n * p.triangles[:, 0]).sum(-1, keepdims=True)], 1))
        fmax = max(len(p) for p in planes)
        pl = np.zeros((len(planes), fmax, 4))
        pl[..., 3] = -1.0
        for i, p in enumerate(planes):
            pl[i, : len(p)] = p
        self._np = dict(triangles=tri, cluster_tri=ctri, cluster_centre=centre,
                        cluster_radius=radius, cluster_index=padded, planes=pl,
                        face_normals=self.mesh.face_normals)
        self.device, self.dtype = torch.device("cpu"), dtype
        self.to(device=device, dtype=dtype)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_decomposed(cls, path: str | Path, **kw) -> "ObjectModel":
        """A DexGraspNet ``meshdata/<code>/coacd/decomposed.obj`` (already normalised)."""
        path = Path(path)
        name = kw.pop("name", path.parent.parent.name if path.parent.name == "coacd" else path.stem)
        return cls(split_decomposed(path), name=name, **kw)

    @classmethod
    def from_mesh_file(cls, path: str | Path, *, normalize: bool = True, coacd_params: dict | None = None,
                       **kw) -> "ObjectModel":
        """Any OBJ/STL/PLY: repaired, DexGraspNet-normalised (unless ``normalize=False``),
        decomposed by coacd (cached)."""
        path = Path(path)
        mesh = load_mesh(path)
        if normalize:
            mesh, _, _ = normalize_dexgraspnet(mesh)
        name = kw.pop("name", path.stem)
        return cls(coacd_pieces(mesh, name=str(path), **(coacd_params or {})), name=name, **kw)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "ObjectModel":
        device = torch.device(device) if device is not None else self.device
        dtype = dtype or self.dtype
        self._t = {k: (torch.tensor(v, device=device) if v.dtype.kind == "i"
                       else torch.tensor(v, dtype=dtype, device=device)) for k, v in self._np.items()}
        self.device, self.dtype = device, dtype
        return self

    # ------------------------------------------------------------------ queries
    def contains(self, points: torch.Tensor, scale: float | torch.Tensor = 1.0) -> torch.Tensor:
        """``points (..., 3)`` -> ``(...)`` bool, inside the union of pieces."""
        p = self._prepare(points) / _as_col(scale, points)
        flat = p.reshape(-1, 3)
        pl = self._t["planes"]  # (K, F, 4)
        out = []
        for chunk in flat.split(_CHUNK):
            s = torch.einsum("kfi,ni->nkf", pl[..., :3], chunk) + pl[..., 3]  # (N, K, F)
            out.append((s.amax(-1) <= 0).any(-1))
        return torch.cat(out).reshape(p.shape[:-1])

    def closest(self, points: torch.Tensor, scale: float | torch.Tensor = 1.0
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``points (..., 3)`` -> ``(signed_distance (...), nearest surface point (..., 3),
        outward normal (..., 3))``, all at ``scale``; differentiable w.r.t. ``points``.

        ``scale`` is a float or a tensor broadcasting against ``points[..., 0]``.
        """
        points = self._prepare(points)
        s = _as_col(scale, points)
        p = points / s
        tri_idx = self._nearest_triangle(p.detach().reshape(-1, 3)).reshape(p.shape[:-1])
        tri = self._t["triangles"][tri_idx]  # (..., 3, 3)
        c = closest_point_on_triangle(p, tri[..., 0, :], tri[..., 1, :], tri[..., 2, :])
        diff = p - c
        dist = torch.sqrt((diff * diff).sum(-1) + 1e-20)
        inside = self.contains(p.detach())
        sign = torch.where(inside, 1.0, -1.0).to(p.dtype)
        fn = self._t["face_normals"][tri_idx]
        normal = torch.where((dist > 1e-7)[..., None], -sign[..., None] * diff / dist[..., None], fn)
        return sign * dist * s[..., 0], c * s, normal

    def signed_distance(self, points: torch.Tensor, scale: float | torch.Tensor = 1.0) -> torch.Tensor:
        """``points (..., 3)`` -> ``(...)``, positive inside, metres at ``scale``."""
        return self.closest(points, scale)[0]

    def _nearest_triangle(self, p: torch.Tensor) -> torch.Tensor:
        """``p (N, 3)`` -> ``(N,)`` index of the exact nearest union triangle (no grad)."""
        t = self._t
        C = t["cluster_centre"].shape[0]
        m = min(_NEAREST_CLUSTERS, C)
        out = []
        with torch.no_grad():
            for chunk in p.split(_CHUNK):
                lb = (torch.cdist(chunk, t["cluster_centre"]) - t["cluster_radius"]).clamp_min(0)  # (n, C)
                lb_sorted, order = lb.sort(dim=1)
                sel = order[:, :m]  # (n, m)
                tri = t["cluster_tri"][sel].flatten(1, 2)  # (n, m*S, 3, 3)
                q = chunk[:, None]
                d = ((closest_point_on_triangle(q, tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]) - q) ** 2).sum(-1)
                best_d, best = d.min(dim=1)
                idx = t["cluster_index"][sel].flatten(1)[torch.arange(len(chunk)), best]
                if m < C:  # verify: no unvisited cluster can hold a closer triangle
                    unsure = lb_sorted[:, m] ** 2 < best_d
                    if unsure.any():
                        idx[unsure] = self._brute_force_nearest(chunk[unsure])
                out.append(idx)
        return torch.cat(out) if out else torch.zeros(0, dtype=torch.long, device=p.device)

    def _brute_force_nearest(self, p: torch.Tensor) -> torch.Tensor:
        tri = self._t["triangles"]
        out = []
        for chunk in p.split(max(1, 2_000_000 // len(tri))):
            q = chunk[:, None]
            d = ((closest_point_on_triangle(q, tri[:, 0], tri[:, 1], tri[:, 2]) - q) ** 2).sum(-1)
            out.append(d.argmin(dim=1))
        return torch.cat(out)

    def _prepare(self, points: torch.Tensor) -> torch.Tensor:
        if points.shape[-1] != 3:
            raise ValueError(f"points: expected shape (..., 3), got {tuple(points.shape)}")
        if not torch.isfinite(points).all():
            raise ValueError("points: contain NaN or Inf")
        return points.to(device=self.device, dtype=self.dtype)

    # ------------------------------------------------------------------ sampling
    def surface_points(self, n: int = 4096, *, scale: float = 1.0, seed: int = 0,
                       oversample: int = 8) -> tuple[torch.Tensor, torch.Tensor]:
        """``(points (n, 3), outward normals (n, 3))`` at ``scale``: farthest-point
        sampling of ``oversample * n`` area-uniform samples of the union's surface (DGTR
        feeds 4,096). Deterministic for ``seed``."""
        dense, face = sample_surface(self.mesh, oversample * n, seed=seed)
        dense_t = torch.as_tensor(dense, dtype=self.dtype, device=self.device)
        idx = farthest_point_sampling(dense_t, n, seed=seed)
        normals = self._t["face_normals"][torch.as_tensor(face, device=self.device)[idx]]
        return dense_t[idx] * scale, normals

    def scaled_pieces(self, scale: float) -> list[trimesh.Trimesh]:
        """Convex pieces at ``scale`` (for the physics scene)."""
        return [trimesh.Trimesh(p.vertices * scale, p.faces, process=False) for p in self.pieces]


def _as_col(scale, like: torch.Tensor) -> torch.Tensor:
    s = torch.as_tensor(scale, dtype=like.dtype, device=like.device)
    return s[..., None] if s.ndim > 0 else s.reshape(1)
