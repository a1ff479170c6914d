"""DGTR's transformer decoder: pre-norm DETR decoder layers, every layer's output returned.

``N`` queries attend to each other, then to the ``M`` encoder points (memory). As in DETR
the query's positional embedding (``query_pos``, the learnable query embedding) is added
to the queries and keys of self-attention and to the queries of cross-attention; the
memory's positional embedding (``memory_pos``) to the keys of cross-attention. Values are
not position-embedded (DETR's and the official DGTR's decoder), unless ``value_pos``: then
cross-attention's values are ``memory + memory_pos`` too, so what a query reads from the
points it attends to includes where they are, not only their (translation-invariant)
PointNet++ features.
"""
from __future__ import annotations

import torch
from torch import nn

__all__ = ["TransformerDecoderLayer", "TransformerDecoder"]


class TransformerDecoderLayer(nn.Module):
    """Pre-norm: ``x = x + Dropout(SelfAttn(LN(x)))``, then cross-attention, then
    ``x = x + Dropout(FFN(LN(x)))`` with ``FFN = Linear -> ReLU -> Dropout -> Linear``.

    Args:
        d_model: width ``D``.
        n_heads: attention heads (``D`` divisible by it).
        ffn: the FFN's hidden width.
        dropout: on attention weights, the FFN's hidden layer and every residual branch.
        value_pos: cross-attention's values are ``memory + memory_pos`` (default: ``memory``).
    """

    def __init__(self, d_model: int = 256, n_heads: int = 4, ffn: int = 256, dropout: float = 0.1,
                 value_pos: bool = False):
        super().__init__()
        self.value_pos = bool(value_pos)
        self.self_attn = nn.MultiheadAttention(d_model, n_heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d_model, n_heads, dropout=dropout, batch_first=True)
        self.linear1, self.linear2 = nn.Linear(d_model, ffn), nn.Linear(ffn, d_model)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d_model), nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.dropout, self.dropout1 = nn.Dropout(dropout), nn.Dropout(dropout)
        self.dropout2, self.dropout3 = nn.Dropout(dropout), nn.Dropout(dropout)

    def forward(self, tgt: torch.Tensor, memory: torch.Tensor, memory_pos: torch.Tensor,
                query_pos: torch.Tensor) -> torch.Tensor:
        """``tgt (B, N, D)``, ``memory (B, M, D)``, ``memory_pos (B, M, D)``,
        ``query_pos (B, N, D)`` -> ``(B, N, D)``."""
        x = self.norm1(tgt)
        q = x + query_pos
        tgt = tgt + self.dropout1(self.self_attn(q, q, x, need_weights=False)[0])
        x = self.norm2(tgt)
        key = memory + memory_pos
        tgt = tgt + self.dropout2(self.cross_attn(x + query_pos, key, key if self.value_pos else memory,
                                                  need_weights=False)[0])
        x = self.norm3(tgt)
        return tgt + self.dropout3(self.linear2(self.dropout(torch.relu(self.linear1(x)))))


class TransformerDecoder(nn.Module):
    """``n_layers`` :class:`TransformerDecoderLayer` and one final LayerNorm shared by every
    layer's output (the pre-norm convention: the residual stream is never normalised
    inside the layers).

    Args: ``n_layers`` ``L``, and ``d_model``, ``n_heads``, ``ffn``, ``dropout``, ``value_pos``
    of each layer.
    """

    def __init__(self, n_layers: int = 4, d_model: int = 256, n_heads: int = 4, ffn: int = 256,
                 dropout: float = 0.1, value_pos: bool = False):
        super().__init__()
        if n_layers < 1:
            raise ValueError(f"TransformerDecoder: n_layers = {n_layers}, need at least 1")
        self.layers = nn.ModuleList(TransformerDecoderLayer(d_model, n_heads, ffn, dropout, value_pos)
                                    for _ in range(n_layers))
        self.norm = nn.LayerNorm(d_model)

    def forward(self, tgt: torch.Tensor, memory: torch.Tensor, memory_pos: torch.Tensor,
                query_pos: torch.Tensor) -> list[torch.Tensor]:
        """``tgt (B, N, D)``, ``memory (B, M, D)``, ``memory_pos (B, M, D)``,
        ``query_pos (B, N, D)`` -> ``L`` tensors ``(B, N, D)``, layer 0 first, each normed."""
        outputs = []
        for layer in self.layers:
            tgt = layer(tgt, memory, memory_pos, query_pos)
            outputs.append(self.norm(tgt))
        return outputs
