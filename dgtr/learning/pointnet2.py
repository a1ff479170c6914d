"""PointNet++ set abstraction in pure torch: farthest point sampling, kNN grouping.

:class:`PointNet2Encoder` turns an object cloud ``points (B, P, 3)`` into ``xyz (B, M, 3)``
and ``features (B, M, C)`` (DGTR: ``M = 128`` points of ``C = 256``) with three
:class:`SetAbstraction` layers. No custom CUDA ops: FPS is a loop over the ``n`` samples,
vectorised over the batch and the cloud; kNN is ``torch.cdist`` + ``topk``.

Grouping (which points are centroids, which are their neighbours) depends only on
pairwise distances, so it is invariant to rotating, translating and uniformly scaling the
cloud. :meth:`PointNet2Encoder.grouping_indices` computes it once (under ``no_grad``) as a
:class:`GroupingIndices`, which ``forward(points, indices=...)`` reuses: a trainer can
cache it per object and skip FPS/kNN, which are most of the forward pass's time.

The shared MLP is ``Linear -> BatchNorm1d -> ReLU`` on channels-last rows (the same maths
as PointNet++'s ``Conv2d 1x1 -> BatchNorm2d -> ReLU``; the Linear has no bias, which
BatchNorm would cancel): BatchNorm normalises over
``B * n * k`` rows (at batch 32, 262k-1M rows per layer) so its statistics are stable and
the layer trains well with Adam; it is deterministic on CPU. ``batch_norm=False`` gives
plain ``Linear -> ReLU``. The first Linear sees ``concat(xyz_j - xyz_i, f_j)`` for centroid
``i`` and neighbour ``j``; it is linear, so when the layer has input features it is applied
to every input point *before* gathering (``W_f f_j + W_x xyz_j`` per point, then
``- W_x xyz_i`` per centroid): the same numbers, ``k * n / P`` times fewer multiplies
(2-8x here), and the gathered rows are ``mlp[0]`` wide instead of ``C + 3``.

Timings of the training step and of the encoder by setting: ``results/README.md``
("DGTR training-step timing") and ``tests/benchmarks/test_perf_dgtr.py``.
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

import torch
from torch import nn

from dgtr.geometry.sampling import farthest_point_sample

__all__ = ["knn", "gather_points", "GroupingIndices", "SetAbstraction",
           "PointNet2Encoder"]

#: the kNN distance matrix is built in chunks of at most this many entries (~128 MB float32)
KNN_CHUNK_ENTRIES = 1 << 25


def knn(query: torch.Tensor, xyz: torch.Tensor, k: int) -> torch.Tensor:
    """The ``k`` nearest points of ``xyz`` to each query point, nearest first.

    Args:
        query: ``(B, M, 3)``.
        xyz: ``(B, P, 3)``, ``k <= P``.
    Returns:
        ``(B, M, k)`` long indices into ``P``. A query point that is one of ``xyz`` has
        itself first (distance 0), ties aside. Distances come from ``torch.cdist``.
    """
    if query.ndim != 3 or xyz.ndim != 3 or query.shape[-1] != 3 or xyz.shape[-1] != 3 or len(query) != len(xyz):
        raise ValueError(f"knn: expected query (B, M, 3) and xyz (B, P, 3), got {tuple(query.shape)} "
                         f"and {tuple(xyz.shape)}")
    B, M, _ = query.shape
    P = xyz.shape[1]
    if not 1 <= k <= P:
        raise ValueError(f"knn: k = {k} neighbours among P = {P} points")
    with torch.no_grad():
        step = max(1, KNN_CHUNK_ENTRIES // max(1, M * P))  # clouds per chunk
        parts = [torch.cdist(query[b:b + step].detach(), xyz[b:b + step].detach())  # (b, M, P)
                 .topk(k, dim=-1, largest=False, sorted=True).indices for b in range(0, B, step)]
    return parts[0] if len(parts) == 1 else torch.cat(parts)


def gather_points(values: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``values (B, P, C)``, ``idx (B, ...)`` long into ``P`` -> ``(B, ..., C)``.

    One ``index_select`` on the flattened ``(B * P, C)`` table (faster on CPU than
    ``torch.gather`` with an expanded index, and its backward is one ``index_add``)."""
    B, P, C = values.shape
    offset = (torch.arange(B, device=idx.device) * P).view((B,) + (1,) * (idx.ndim - 1))
    flat = (idx + offset).reshape(-1)  # (B * ...)
    return values.reshape(B * P, C).index_select(0, flat).reshape(idx.shape + (C,))


@dataclasses.dataclass(frozen=True)
class GroupingIndices:
    """FPS and kNN indices of every set-abstraction layer, for a batch of ``B`` clouds.

    ``centroids[l]``: ``(B, n_l)`` long, layer ``l``'s centroids among its input points
    (layer 0's input is the cloud, layer ``l``'s the centroids of layer ``l - 1``).
    ``neighbours[l]``: ``(B, n_l, k_l)`` long, each centroid's ``k_l`` nearest input points.

    Cache per object with a batch of one and assemble batches with :meth:`cat`; valid for
    the same cloud (same point order) rotated, translated or uniformly scaled.
    """
    centroids: tuple[torch.Tensor, ...]
    neighbours: tuple[torch.Tensor, ...]

    def __len__(self) -> int:
        return len(self.centroids[0])

    def select(self, index) -> "GroupingIndices":
        """The clouds ``index`` (an int, slice or index tensor) of the batch."""
        if isinstance(index, int):
            index = slice(index, index + 1) if index != -1 else slice(-1, None)
        return GroupingIndices(tuple(c[index] for c in self.centroids), tuple(n[index] for n in self.neighbours))

    def to(self, device) -> "GroupingIndices":
        return GroupingIndices(tuple(c.to(device) for c in self.centroids),
                               tuple(n.to(device) for n in self.neighbours))

    @staticmethod
    def cat(parts: Sequence["GroupingIndices"]) -> "GroupingIndices":
        """Concatenate batches (e.g. cached single-object indices) along the batch."""
        parts = list(parts)
        return GroupingIndices(tuple(torch.cat(c) for c in zip(*(p.centroids for p in parts))),
                               tuple(torch.cat(n) for n in zip(*(p.neighbours for p in parts))))


class SetAbstraction(nn.Module):
    """One PointNet++ set abstraction: ``n_centroids`` FPS centroids, each with its ``k``
    nearest input points, a shared MLP on ``concat(xyz_j - xyz_i, f_j)``, max over the ``k``.

    Args:
        n_centroids: centroids ``n``.
        k: neighbours per centroid (the centroid itself included: it is its own nearest).
        in_channels: input feature width ``C`` (0: xyz only).
        mlp: output widths of the shared MLP's layers; the first takes ``C + 3``.
        batch_norm: ``Linear -> BatchNorm1d -> ReLU`` (default) or ``Linear -> ReLU``.
        project_before_gather: apply the first Linear per input point, then gather (exact,
            fewer multiplies); ``None``: when ``in_channels > 0``.
    """

    def __init__(self, n_centroids: int, k: int, in_channels: int, mlp: Sequence[int], *,
                 batch_norm: bool = True, project_before_gather: bool | None = None):
        super().__init__()
        if not mlp:
            raise ValueError("SetAbstraction: mlp needs at least one layer")
        self.n_centroids, self.k, self.in_channels = int(n_centroids), int(k), int(in_channels)
        self.out_channels = int(mlp[-1])
        self.project_before_gather = in_channels > 0 if project_before_gather is None else bool(project_before_gather)
        widths = [in_channels + 3, *mlp]
        # no Linear bias before BatchNorm: BatchNorm subtracts the mean (and addmm's bias
        # broadcast would cost one more pass over the largest tensors)
        self.linears = nn.ModuleList(nn.Linear(a, b, bias=not batch_norm) for a, b in zip(widths[:-1], widths[1:]))
        self.norms = nn.ModuleList(nn.BatchNorm1d(b) if batch_norm else nn.Identity() for b in widths[1:])

    def group(self, xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``xyz (B, P, 3)`` -> ``(centroids (B, n), neighbours (B, n, k))`` long indices."""
        centroids = farthest_point_sample(xyz, self.n_centroids)
        neighbours = knn(gather_points(xyz, centroids), xyz, self.k)
        return centroids, neighbours

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None = None,
                centroids: torch.Tensor | None = None,
                neighbours: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Args:
            xyz: ``(B, P, 3)`` input points.
            features: ``(B, P, C)`` or ``None`` when ``in_channels == 0``.
            centroids, neighbours: ``(B, n)`` and ``(B, n, k)`` from :meth:`group`
                (computed when ``None``).
        Returns:
            ``(new_xyz (B, n, 3), new_features (B, n, mlp[-1]))``.
        """
        got = 0 if features is None else features.shape[-1]
        if got != self.in_channels:
            raise ValueError(f"features: expected {self.in_channels} channels, got "
                             f"{'None' if features is None else tuple(features.shape)}")
        if centroids is None or neighbours is None:
            centroids, neighbours = self.group(xyz)
        B, n, k = neighbours.shape
        new_xyz = gather_points(xyz, centroids)  # (B, n, 3)
        first = self.linears[0]
        if self.project_before_gather:
            w_xyz = first.weight[:, :3]  # (C1, 3)
            per_point = xyz @ w_xyz.T  # (B, P, C1)
            if features is not None:
                per_point = per_point + features @ first.weight[:, 3:].T
            per_centroid = new_xyz @ w_xyz.T  # (B, n, C1)
            if first.bias is not None:
                per_centroid = per_centroid - first.bias
            h = gather_points(per_point, neighbours).sub_(per_centroid.unsqueeze(2))  # (B, n, k, C1)
        else:
            grouped = gather_points(xyz, neighbours) - new_xyz.unsqueeze(2)  # (B, n, k, 3)
            if features is not None:
                grouped = torch.cat([grouped, gather_points(features, neighbours)], dim=-1)  # (B, n, k, C + 3)
            h = first(grouped)  # (B, n, k, C1)
        h = h.reshape(B * n * k, -1)
        last = len(self.norms) - 1
        for i, norm in enumerate(self.norms):
            if i:
                h = self.linears[i](h)
            h = norm(h)
            if i < last:
                h = torch.relu_(h)  # in place: BatchNorm's backward needs its input, not its output
        # max over the k neighbours, then the last ReLU: the same numbers (ReLU is monotone)
        # on a k times smaller tensor
        return new_xyz, torch.relu(h.reshape(B, n, k, -1).max(dim=2).values)  # (B, n, C_out)


class PointNet2Encoder(nn.Module):
    """Three set-abstraction layers and a Linear: ``points (B, P, 3)`` -> ``(xyz (B, M, 3),
    features (B, M, out_channels))`` with ``M = n_centroids[-1]``.

    Args:
        n_centroids: per layer (DGTR: 1024, 512, 128).
        k: neighbours per layer (32, 16, 8).
        mlps: the shared MLPs' widths per layer ((64, 64, 128), (128, 128, 256), (256, 256, 512)).
        out_channels: the final Linear's width (the decoder's ``d_model``, 256).
        batch_norm, project_before_gather: see :class:`SetAbstraction`.
    """

    def __init__(self, n_centroids: Sequence[int] = (1024, 512, 128), k: Sequence[int] = (32, 16, 8),
                 mlps: Sequence[Sequence[int]] = ((64, 64, 128), (128, 128, 256), (256, 256, 512)),
                 out_channels: int = 256, *, batch_norm: bool = True,
                 project_before_gather: bool | None = None):
        super().__init__()
        if not len(n_centroids) == len(k) == len(mlps) >= 1:
            raise ValueError(f"PointNet2Encoder: n_centroids {tuple(n_centroids)}, k {tuple(k)} and "
                             f"{len(mlps)} mlps must have one entry per layer")
        layers, channels, size = [], 0, None
        for n, kk, mlp in zip(n_centroids, k, mlps):
            if size is not None and not (n <= size and kk <= size):
                raise ValueError(f"PointNet2Encoder: a layer of {n} centroids, k = {kk} after one of {size}")
            layers.append(SetAbstraction(n, kk, channels, mlp, batch_norm=batch_norm,
                                         project_before_gather=project_before_gather))
            channels, size = mlp[-1], n
        self.layers = nn.ModuleList(layers)
        self.out = nn.Linear(channels, out_channels)
        self.min_points = max(int(n_centroids[0]), int(k[0]))

    def grouping_indices(self, points: torch.Tensor) -> GroupingIndices:
        """``points (B, P, 3)`` -> every layer's FPS and kNN indices (no gradient, float32
        or wider even under autocast)."""
        with torch.no_grad(), torch.autocast(points.device.type, enabled=False):
            xyz = points.detach()
            if xyz.dtype in (torch.float16, torch.bfloat16):
                xyz = xyz.float()
            centroids, neighbours = [], []
            for layer in self.layers:
                c, nb = layer.group(xyz)
                centroids.append(c)
                neighbours.append(nb)
                xyz = gather_points(xyz, c)
        return GroupingIndices(tuple(centroids), tuple(neighbours))

    def check_indices(self, indices: GroupingIndices, batch: int, n_points: int) -> None:
        """Raise ``ValueError`` unless ``indices`` has this encoder's shapes for ``batch``
        clouds of ``n_points`` points (values are not range-checked)."""
        if len(indices.centroids) != len(self.layers) or len(indices.neighbours) != len(self.layers):
            raise ValueError(f"indices: {len(indices.centroids)} layers of centroids and {len(indices.neighbours)} "
                             f"of neighbours, expected {len(self.layers)}")
        for i, (layer, c, nb) in enumerate(zip(self.layers, indices.centroids, indices.neighbours)):
            want_c, want_n = (batch, layer.n_centroids), (batch, layer.n_centroids, layer.k)
            if tuple(c.shape) != want_c or tuple(nb.shape) != want_n:
                raise ValueError(f"indices: layer {i} centroids {tuple(c.shape)} and neighbours {tuple(nb.shape)}, "
                                 f"expected {want_c} and {want_n}")
            if c.dtype != torch.long or nb.dtype != torch.long:
                raise ValueError(f"indices: layer {i} must be torch.long, got {c.dtype} and {nb.dtype}")

    def forward(self, points: torch.Tensor,
                indices: GroupingIndices | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Args:
            points: ``(B, P, 3)`` with ``P >= n_centroids[0]``.
            indices: from :meth:`grouping_indices` for these clouds (computed when ``None``).
        Returns:
            ``(xyz (B, M, 3), features (B, M, out_channels))``.
        """
        if indices is None:
            indices = self.grouping_indices(points)
        else:
            self.check_indices(indices, points.shape[0], points.shape[1])
        xyz, features = points, None
        for layer, c, nb in zip(self.layers, indices.centroids, indices.neighbours):
            xyz, features = layer(xyz, features, c, nb)
        return xyz, self.out(features)
