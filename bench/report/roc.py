"""ROC curves and their AUC for a score (Q1, the stability margin) against simulated success.

The AUC is the Mann-Whitney statistic: the probability that a random successful grasp
scores higher than a random failed one, ties counted one half. It is the area under
:func:`roc_curve`'s points (which step through tied scores together), NaN when one class
is absent or no score is finite.
"""
from __future__ import annotations

import numpy as np
from scipy.stats import rankdata

__all__ = ["roc_auc", "roc_curve"]


def _clean(scores, labels) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(scores, dtype=np.float64).ravel()
    y = np.asarray(labels).astype(bool).ravel()
    if s.shape != y.shape:
        raise ValueError(f"scores {s.shape} and labels {y.shape} must have one entry per grasp")
    keep = np.isfinite(s)
    return s[keep], y[keep]


def roc_auc(scores, labels) -> float:
    """``scores (B,)`` float, ``labels (B,)`` bool (success) -> AUC in [0, 1], or NaN.
    Grasps with a non-finite score are left out."""
    s, y = _clean(scores, labels)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(s)  # ties get their mean rank
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def roc_curve(scores, labels) -> tuple[np.ndarray, np.ndarray]:
    """``(fpr (K,), tpr (K,))`` from (0, 0) to (1, 1), one point per distinct score
    threshold (``score >= threshold`` predicts success); empty arrays when one class is absent."""
    s, y = _clean(scores, labels)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return np.zeros(0), np.zeros(0)
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    last = np.r_[np.flatnonzero(np.diff(s) != 0), len(s) - 1]  # the last index of each tied block
    tp = np.cumsum(y)[last]
    fp = np.cumsum(~y)[last]
    return np.r_[0.0, fp / n_neg], np.r_[0.0, tp / n_pos]
