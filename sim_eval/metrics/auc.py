"""ROC AUC of a score against a binary outcome (Mann-Whitney, ties counted half).

    roc_auc(q1, success_all)   # P(score of a held grasp > score of a dropped one)

``bench run`` reports, per method, how well Q1 (an analytic grasp metric) and the
stability margin rank the grasps the simulator holds above those it drops
(``summary.csv``'s ``q1_auc`` and ``margin_auc``): 1 when every held grasp scores above
every dropped one, 0.5 for a score that carries no information (or all ties), 0 when the
order is reversed. Written from the definition:

    AUC = (R_pos - n_pos (n_pos + 1) / 2) / (n_pos n_neg)

with ``R_pos`` the sum of the positives' ranks among all scores (ties get their average
rank), which equals the fraction of (positive, negative) pairs ordered right, a tie
counting 1/2; it is the area under :func:`roc_curve`'s points.
"""
from __future__ import annotations

import numpy as np

__all__ = ["roc_auc", "roc_curve", "average_ranks"]


def average_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 1..N of ``x (N,)``, tied values sharing their average rank: ``(N,)`` float."""
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    order = np.argsort(x, kind="mergesort")
    xs = x[order]
    starts = np.flatnonzero(np.r_[True, xs[1:] != xs[:-1]])  # first index of each run of ties
    ends = np.r_[starts[1:], len(xs)]
    mean_rank = 0.5 * (starts + 1 + ends)  # mean of ranks starts+1 .. ends
    ranks = np.empty(len(x))
    ranks[order] = np.repeat(mean_rank, ends - starts)
    return ranks


def roc_auc(scores, labels) -> float:
    """ROC AUC of ``scores (N,)`` (higher = more likely positive) for ``labels (N,)``
    (bool, or 0/1). Pairs with a non-finite score are left out; NaN when what is left
    lacks a positive or a negative.

    Raises:
        ValueError: ``scores`` and ``labels`` of different lengths, or labels other than 0/1.
    """
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(labels).reshape(-1)
    if len(s) != len(y):
        raise ValueError(f"scores, labels: expected the same length, got {len(s)} and {len(y)}")
    if y.dtype != bool:
        if not np.isin(y, (0, 1)).all():
            raise ValueError(f"labels: expected bool or 0/1, got values {sorted(set(np.unique(y).tolist()))[:5]}")
        y = y.astype(bool)
    keep = np.isfinite(s)
    s, y = s[keep], y[keep]
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return np.nan  # one object: rows holding it compare equal
    r_pos = average_ranks(s)[y].sum()
    return float((r_pos - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def roc_curve(scores, labels) -> tuple[np.ndarray, np.ndarray]:
    """``(fpr (K,), tpr (K,))`` from (0, 0) to (1, 1): one point per distinct threshold of
    ``scores (N,)`` (``score >= threshold`` predicts positive, tied scores step together),
    pairs with a non-finite score left out; empty arrays when a class is missing."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(labels).reshape(-1).astype(bool)
    if len(s) != len(y):
        raise ValueError(f"scores, labels: expected the same length, got {len(s)} and {len(y)}")
    keep = np.isfinite(s)
    s, y = s[keep], y[keep]
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return np.zeros(0), np.zeros(0)
    order = np.argsort(-s, kind="mergesort")
    s, y = s[order], y[order]
    last = np.r_[np.flatnonzero(np.diff(s) != 0), len(s) - 1]  # the last index of each run of ties
    return np.r_[0.0, np.cumsum(~y)[last] / n_neg], np.r_[0.0, np.cumsum(y)[last] / n_pos]
