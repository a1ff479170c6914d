"""DGTR: PointNet++ encoder, ``N`` learnable grasp queries, a transformer decoder, three heads.

::

    model = build_dgtr(DGTRConfig())
    outputs = model(points)                  # points (B, P, 3), metres, object frame at its scale
    grasps = model.predict_grasps(points, scale)  # B GraspBatch of N grasps each

``outputs`` is the contract of :mod:`dgtr.model` (last decoder layer at the top level,
layers ``0 .. L-2`` in ``aux_outputs``). The heads are shared by every decoder layer:

- translation: ``(2 sigmoid(x) - 1) * translation_range`` per axis (metres); with
  ``translation = "anchor"`` (not the paper's) that is an offset from an anchor on the
  object: a softmax attention of the query over the encoder's ``M`` sampled points, their
  xyz averaged by it (so the anchor is a convex combination of object points and moves
  with the object's extent and shape);
- joints: ``lower + sigmoid(x) * (upper - lower)`` (the hand's joint limits);
- rotation: ``"quat"``: 4 numbers normalised to a unit quaternion wxyz (``rotation_raw``);
  ``"6d"``: Zhou et al.'s 6-D representation (``rotation_raw`` the network's 6 numbers,
  the matrix by Gram-Schmidt).

The decoder's input is DETR's: ``tgt`` zeros, ``query_pos`` the learnable query embedding,
``memory`` the encoder's 128 point features with ``memory_pos`` an MLP of their xyz
(added to cross-attention's keys, and with ``value_pos`` to its values too).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import torch
from torch import nn

from dgtr.errors import UsageError
from dgtr.geometry.rotations import quaternion_to_matrix, rot6d_to_matrix
from dgtr.grasp import GraspBatch
from dgtr.hand.joints import NUM_JOINTS, joint_limits
from dgtr.learning.blocks import mlp
from dgtr.learning.pointnet2 import GroupingIndices, PointNet2Encoder
from dgtr.model.transformer import TransformerDecoder

__all__ = ["DGTRConfig", "DGTR", "PositionEmbedding", "build_dgtr", "ROTATION_DIMS", "POS_NORMS", "TRANSLATIONS"]

#: rotation representation -> the rotation head's output width
ROTATION_DIMS = {"quat": 4, "6d": 6}
#: the position MLP's normalisation: none (``Linear -> ReLU``), or ``Linear -> BatchNorm -> ReLU``
#: per hidden layer (the official model's): it rescales the encoder points' xyz (|xyz| <= 0.11 m)
#: to unit spread per channel, so the memory's positional embedding varies across the
#: points as much as its features do
POS_NORMS = ("none", "batch")
#: the translation head's parameterisation: the paper's absolute position, or an offset from
#: an attention-weighted anchor on the object's sampled points
TRANSLATIONS = ("absolute", "anchor")


@dataclasses.dataclass(frozen=True)
class DGTRConfig:
    """Every number of the model (defaults: the DGTR paper's and its released config).

    ``n_points`` is the cloud size the data gives (the model accepts any ``P >=
    sa_centroids[0]``). ``sa_batch_norm``: BatchNorm in the set-abstraction MLPs (see
    :mod:`dgtr.learning.pointnet2`).
    """
    n_points: int = 4096
    sa_centroids: tuple[int, ...] = (1024, 512, 128)
    sa_k: tuple[int, ...] = (32, 16, 8)
    sa_mlps: tuple[tuple[int, ...], ...] = ((64, 64, 128), (128, 128, 256), (256, 256, 512))
    sa_batch_norm: bool = True
    pos_hidden: tuple[int, ...] = (64, 128, 256)  # position MLP 3 -> 64 -> 128 -> 256 -> d_model
    pos_norm: str = "none"  # "batch": BatchNorm after every hidden Linear of the position MLP
    d_model: int = 256
    n_heads: int = 4
    ffn: int = 256
    dropout: float = 0.1
    value_pos: bool = False  # cross-attention values carry the memory's positional embedding (not the paper's)
    n_layers: int = 4
    n_queries: int = 16
    translation_range: float = 0.22  # metres, per axis
    translation: str = "absolute"  # "anchor": an offset from an attention-weighted object point (not the paper's)
    rotation: str = "quat"
    head_hidden: int = 256  # the heads are Linear-ReLU-Linear-ReLU-Linear

    def __post_init__(self) -> None:
        for name in ("sa_centroids", "sa_k", "pos_hidden"):
            object.__setattr__(self, name, tuple(int(v) for v in getattr(self, name)))
        object.__setattr__(self, "sa_mlps", tuple(tuple(int(v) for v in m) for m in self.sa_mlps))
        if self.pos_norm not in POS_NORMS:
            raise UsageError(f"DGTRConfig.pos_norm: {self.pos_norm!r}, expected one of {list(POS_NORMS)}")
        if self.translation not in TRANSLATIONS:
            raise UsageError(f"DGTRConfig.translation: {self.translation!r}, expected one of {list(TRANSLATIONS)}")
        if self.rotation not in ROTATION_DIMS:
            raise UsageError(f"DGTRConfig.rotation: {self.rotation!r}, expected one of {sorted(ROTATION_DIMS)}")
        if not len(self.sa_centroids) == len(self.sa_k) == len(self.sa_mlps) >= 1:
            raise UsageError(f"DGTRConfig: sa_centroids {self.sa_centroids}, sa_k {self.sa_k} and sa_mlps "
                             f"({len(self.sa_mlps)} layers) need one entry per set-abstraction layer")
        sizes = (self.n_points,) + self.sa_centroids
        for i, (n, k) in enumerate(zip(self.sa_centroids, self.sa_k)):
            if not (1 <= n <= sizes[i] and 1 <= k <= sizes[i]):
                raise UsageError(f"DGTRConfig: set-abstraction layer {i} has {n} centroids and k = {k} "
                                 f"from {sizes[i]} points")
        positive = dict(d_model=self.d_model, n_heads=self.n_heads, ffn=self.ffn, n_layers=self.n_layers,
                        n_queries=self.n_queries, head_hidden=self.head_hidden)
        for name, v in positive.items():
            if int(v) != v or v < 1:
                raise UsageError(f"DGTRConfig.{name}: {v!r}, expected a positive integer")
        if self.d_model % self.n_heads:
            raise UsageError(f"DGTRConfig: d_model {self.d_model} is not divisible by n_heads {self.n_heads}")
        if not 0 <= self.dropout < 1:
            raise UsageError(f"DGTRConfig.dropout: {self.dropout}, expected in [0, 1)")
        if not (math.isfinite(self.translation_range) and self.translation_range > 0):
            raise UsageError(f"DGTRConfig.translation_range: {self.translation_range}, expected > 0 metres")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able: tuples become lists."""
        return {f.name: _listify(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "DGTRConfig":
        """Inverse of :meth:`to_dict`; missing keys take the defaults, unknown keys raise."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise UsageError(f"DGTRConfig: unknown keys {unknown}; known: {sorted(names)}")
        return cls(**dict(d))


def _listify(v):
    return [_listify(x) for x in v] if isinstance(v, (tuple, list)) else v


class DGTR(nn.Module):
    """Args (see :class:`DGTRConfig` for what each is; :func:`build_dgtr` passes them):
        encoder: a :class:`PointNet2Encoder` whose ``out_channels`` is ``d_model``.
        decoder: a :class:`TransformerDecoder` of width ``d_model``.
        pos_hidden: hidden widths of the position MLP ``3 -> ... -> d_model``.
        n_queries, d_model, head_hidden, translation_range, rotation, pos_norm, translation.
    """

    def __init__(self, encoder: PointNet2Encoder, decoder: TransformerDecoder, *, pos_hidden: tuple[int, ...],
                 n_queries: int, d_model: int, head_hidden: int, translation_range: float, rotation: str,
                 pos_norm: str = "none", translation: str = "absolute"):
        super().__init__()
        if translation not in TRANSLATIONS:
            raise UsageError(f"translation: {translation!r}, expected one of {list(TRANSLATIONS)}")
        if rotation not in ROTATION_DIMS:
            raise UsageError(f"rotation: {rotation!r}, expected one of {sorted(ROTATION_DIMS)}")
        self.encoder, self.decoder = encoder, decoder
        if pos_norm not in POS_NORMS:
            raise UsageError(f"pos_norm: {pos_norm!r}, expected one of {list(POS_NORMS)}")
        self.position_embedding = (mlp([3, *pos_hidden, d_model]) if pos_norm == "none"
                                   else PositionEmbedding([3, *pos_hidden, d_model]))
        self.query_embedding = nn.Parameter(torch.empty(n_queries, d_model))
        nn.init.normal_(self.query_embedding)  # nn.Embedding's initialisation, DETR's query_embed
        self.translation_head = mlp([d_model, head_hidden, head_hidden, 3])
        self.translation = translation
        if translation == "anchor":  # the anchor's attention: queries from the decoder, keys from the memory
            self.anchor_query = nn.Linear(d_model, d_model)
            self.anchor_key = nn.Linear(d_model, d_model)
        self.rotation_head = mlp([d_model, head_hidden, head_hidden, ROTATION_DIMS[rotation]])
        self.joints_head = mlp([d_model, head_hidden, head_hidden, NUM_JOINTS])
        self.rotation, self.translation_range = rotation, float(translation_range)
        lower, upper = joint_limits(dtype=torch.float32)
        self.register_buffer("joint_lower", lower)  # (22,) radians
        self.register_buffer("joint_upper", upper)  # (22,)

    @property
    def n_queries(self) -> int:
        return self.query_embedding.shape[0]

    def check_points(self, points: torch.Tensor) -> None:
        """Raise ``ValueError`` unless ``points`` is a finite ``(B, P, 3)`` float tensor
        with ``B >= 1`` and ``P`` at least the first set-abstraction layer's centroids."""
        if not isinstance(points, torch.Tensor):
            raise ValueError(f"points: expected a (B, P, 3) tensor, got {type(points).__name__}")
        if points.ndim != 3 or points.shape[-1] != 3 or points.shape[0] < 1:
            raise ValueError(f"points: expected shape (B, P, 3), got {tuple(points.shape)}")
        if not points.is_floating_point():
            raise ValueError(f"points: expected a float tensor, got {points.dtype}")
        if points.shape[1] < self.encoder.min_points:
            raise ValueError(f"points: {points.shape[1]} points per cloud (shape {tuple(points.shape)}), the "
                             f"encoder samples {self.encoder.min_points}: need P >= {self.encoder.min_points}")
        bad = ~torch.isfinite(points).reshape(points.shape[0], -1).all(dim=1)
        if bad.any():
            raise ValueError(f"points: NaN or Inf in clouds {bad.nonzero().flatten()[:5].tolist()}")

    def grouping_indices(self, points: torch.Tensor) -> GroupingIndices:
        """``points (B, P, 3)`` -> the encoder's FPS/kNN indices, to cache and pass to
        :meth:`forward` (valid for the same clouds rotated, translated or scaled)."""
        self.check_points(points)
        return self.encoder.grouping_indices(points)

    def forward(self, points: torch.Tensor, indices: GroupingIndices | None = None) -> dict[str, Any]:
        """``points (B, P, 3)`` -> the output dict of :mod:`dgtr.model`::

            translation (B, N, 3), rotation (B, N, 3, 3), rotation_raw (B, N, 4 or 6),
            joints (B, N, 22), aux_outputs: L - 1 dicts of the same keys (layers 0 .. L-2)

        ``indices``: from :meth:`grouping_indices` (computed when ``None``). Under
        ``torch.autocast`` the encoder and decoder run in the low precision, the heads
        and the rotation maths in float32 (the outputs are float32).
        """
        self.check_points(points)
        xyz, memory = self.encoder(points, indices)  # (B, M, 3), (B, M, D)
        memory_pos = self.position_embedding(xyz)  # (B, M, D)
        B = points.shape[0]
        query_pos = self.query_embedding.unsqueeze(0).expand(B, -1, -1)  # (B, N, D)
        hs = self.decoder(torch.zeros_like(query_pos), memory, memory_pos, query_pos)  # L x (B, N, D)
        with torch.autocast(points.device.type, enabled=False):  # heads and rotations in float32 or wider
            h = _wide(torch.stack(hs))  # (L, B, N, D)
            anchor = (self._anchor(h, _wide(memory + memory_pos), _wide(xyz)) if self.translation == "anchor"
                      else None)
            heads = self._heads(h, anchor)  # each (L, B, N, ...)
        layers = [{key: value[i] for key, value in heads.items()} for i in range(len(hs))]
        out: dict[str, Any] = dict(layers[-1])
        out["aux_outputs"] = layers[:-1]
        return out

    def _anchor(self, h: torch.Tensor, keys: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        """``h (L, B, N, D)``, ``keys (B, M, D)`` (memory + its positional embedding),
        ``xyz (B, M, 3)`` -> each query's anchor ``(L, B, N, 3)``: the points' xyz averaged
        by the softmax over ``M`` of the scaled dot product of ``anchor_query(h)`` and
        ``anchor_key(keys)``."""
        logits = torch.einsum("lbnd,bmd->lbnm", self.anchor_query(h), self.anchor_key(keys))
        weights = torch.softmax(logits / math.sqrt(h.shape[-1]), dim=-1)
        return torch.einsum("lbnm,bmc->lbnc", weights, xyz.to(weights.dtype))

    def _heads(self, h: torch.Tensor, anchor: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """``h (..., D)`` (and the ``(..., 3)`` anchor with ``translation = "anchor"``) ->
        translation ``(..., 3)``, rotation ``(..., 3, 3)``, rotation_raw ``(..., 4 or 6)``,
        joints ``(..., 22)``."""
        translation = (2 * torch.sigmoid(self.translation_head(h)) - 1) * self.translation_range
        unit = torch.sigmoid(self.joints_head(h))
        joints = self.joint_lower.to(unit.dtype) + unit * (self.joint_upper - self.joint_lower).to(unit.dtype)
        raw = self.rotation_head(h)
        if self.rotation == "quat":
            raw = raw / raw.norm(dim=-1, keepdim=True).clamp_min(1e-8)  # unit wxyz
            rotation = quaternion_to_matrix(raw)
        else:
            rotation = rot6d_to_matrix(raw)
        if anchor is not None:
            translation = anchor + translation
        return dict(translation=translation, rotation=rotation, rotation_raw=raw, joints=joints)

    @torch.no_grad()
    def predict_grasps(self, points: torch.Tensor, scale: torch.Tensor | float,
                       indices: GroupingIndices | None = None) -> list[GraspBatch]:
        """The last decoder layer's ``N`` grasps of each cloud, in eval mode (the model's
        train/eval mode is restored afterwards).

        Args:
            points: ``(B, P, 3)``.
            scale: ``(B,)`` (or a float for all): each object's scale, carried into the grasps.
        Returns:
            ``B`` :class:`GraspBatch` of ``N`` grasps, on ``points``' device and dtype.
        """
        self.check_points(points)
        B = points.shape[0]
        s = torch.as_tensor(scale, dtype=points.dtype, device=points.device).reshape(-1)
        if s.numel() == 1:
            s = s.expand(B)
        if s.shape != (B,):
            raise ValueError(f"scale: expected shape ({B},) or a float, got {tuple(s.shape)}")
        was_training = self.training
        self.eval()
        try:
            out = self(points, indices)
        finally:
            self.train(was_training)
        N = out["translation"].shape[1]
        return [GraspBatch(out["translation"][b].to(points.dtype), out["rotation"][b].to(points.dtype),
                           out["joints"][b].to(points.dtype), s[b].expand(N).clone()) for b in range(B)]


def _wide(x: torch.Tensor) -> torch.Tensor:
    """float16/bfloat16 -> float32 (the heads' precision); wider dtypes unchanged."""
    return x.float() if x.dtype in (torch.float16, torch.bfloat16) else x


class PositionEmbedding(nn.Module):
    """``Linear -> BatchNorm -> ReLU`` per hidden layer, then a ``Linear``: ``xyz (B, M, 3)
    -> (B, M, D)``, BatchNorm over the ``B * M`` memory points (``pos_norm = "batch"``)."""

    def __init__(self, widths: list[int]):
        super().__init__()
        self.linears = nn.ModuleList(nn.Linear(a, b, bias=i == len(widths) - 2)
                                     for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])))
        self.norms = nn.ModuleList(nn.BatchNorm1d(b) for b in widths[1:-1])

    def forward(self, xyz: torch.Tensor) -> torch.Tensor:
        h = xyz.reshape(-1, xyz.shape[-1])
        for linear, norm in zip(self.linears[:-1], self.norms):
            h = torch.relu(norm(linear(h)))
        return self.linears[-1](h).reshape(*xyz.shape[:-1], -1)


def build_dgtr(config: DGTRConfig) -> DGTR:
    """The model of ``config`` (initialised from torch's global RNG: seed it for a repeatable init)."""
    c = config
    encoder = PointNet2Encoder(n_centroids=c.sa_centroids, k=c.sa_k, mlps=c.sa_mlps, out_channels=c.d_model,
                               batch_norm=c.sa_batch_norm)
    decoder = TransformerDecoder(n_layers=c.n_layers, d_model=c.d_model, n_heads=c.n_heads, ffn=c.ffn,
                                 dropout=c.dropout, value_pos=c.value_pos)
    return DGTR(encoder, decoder, pos_hidden=c.pos_hidden, n_queries=c.n_queries, d_model=c.d_model,
                head_hidden=c.head_hidden, translation_range=c.translation_range, rotation=c.rotation,
                pos_norm=c.pos_norm, translation=c.translation)
