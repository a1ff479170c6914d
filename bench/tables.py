"""The result tables of ``bench run``: column schemas and row builders (named columns).

- ``grasps.csv`` (:data:`GRASP_COLUMNS`): one row per grasp; its last columns,
  ``margin_g`` (the minimum over directions) and ``margin_g_<dir>``, hold the stability
  margin (:mod:`sim_eval.physics.margin`) with ``bench run --margin``, and are empty
  without it.
- ``objects.csv`` (:data:`OBJECT_COLUMNS`): one row per (method, object).
- ``summary.csv`` (:data:`bench.summary.SUMMARY_COLUMNS`): one row per method.

Rows are dicts keyed by column; :class:`bench.journal.RunFolder` commits them object
by object and writes the tables when a run is complete.
"""
from __future__ import annotations

import numpy as np

from sim_eval.metrics.diversity import DIVERSITY_KEYS
from sim_eval.physics.protocol import DIRECTION_NAMES

__all__ = ["GRASP_COLUMNS", "OBJECT_COLUMNS", "grasp_rows", "object_row", "empty_object_row"]

GRASP_COLUMNS = (["method", "object", "scale", "grasp_index", "q1", "pen_cm", "hand_depth_cm", "success_any",
                  "success_all"]
                 + [f"held_{d}" for d in DIRECTION_NAMES] + [f"disp_m_{d}" for d in DIRECTION_NAMES]
                 + [f"rot_deg_{d}" for d in DIRECTION_NAMES] + ["reason"]
                 + ["margin_g"] + [f"margin_g_{d}" for d in DIRECTION_NAMES])
OBJECT_COLUMNS = (["method", "object", "n_grasps", "q1", "pen_cm", "hand_depth_cm", "success_any", "success_all"]
                  + list(DIVERSITY_KEYS) + ["sim_seconds", "t_inf_ms"])


def grasp_rows(method: str, code: str, scales: np.ndarray, r: dict) -> list[dict]:
    """Rows of one object's grasps from :func:`bench.evaluate.evaluate_object`'s ``r``
    (``r["margin_g"]``: ``(B, 6)``, or ``None``: empty margin cells)."""
    s_any, s_all = r["held"].any(1), r["held"].all(1)
    margin = r.get("margin_g")
    rows = []
    for b in range(len(scales)):
        row = dict(method=method, object=code, scale=f"{scales[b]:.6g}", grasp_index=b, q1=f"{r['q1'][b]:.6f}",
                   pen_cm=f"{r['pen_cm'][b]:.6f}", hand_depth_cm=f"{r['hand_depth_cm'][b]:.6f}", success_any=int(s_any[b]), success_all=int(s_all[b]),
                   reason=r["reason"][b])
        for i, d in enumerate(DIRECTION_NAMES):
            row[f"held_{d}"] = int(r["held"][b, i])
            row[f"disp_m_{d}"] = f"{r['displacement'][b, i]:.6f}"
            row[f"rot_deg_{d}"] = f"{r['rotation_deg'][b, i]:.3f}"
            row[f"margin_g_{d}"] = "" if margin is None else f"{margin[b, i]:.4f}"
        row["margin_g"] = "" if margin is None else f"{margin[b].min():.4f}"  # NaN in all six, or in none
        rows.append(row)
    return rows


def _ms(t_inf: float | None) -> str:
    return "" if t_inf is None else f"{t_inf:.3f}"


def object_row(method: str, code: str, r: dict, t_inf: float | None = None) -> dict:
    """The (method, object) row: counts, means, the object's diversity, and the method's
    batch-1 inference time on it in ms (``t_inf``; blank when not timed)."""
    s_any, s_all = r["held"].any(1), r["held"].all(1)
    pen, depth = r["pen_cm"], r["hand_depth_cm"]
    row = dict(method=method, object=code, n_grasps=len(r["q1"]), q1=f"{r['q1'].mean():.6f}",
               pen_cm=f"{np.nanmean(pen):.6f}" if np.isfinite(pen).any() else "nan",
               hand_depth_cm=f"{np.nanmean(depth):.6f}" if np.isfinite(depth).any() else "nan",
               success_any=f"{100 * s_any.mean():.3f}", success_all=f"{100 * s_all.mean():.3f}",
               sim_seconds=f"{r['seconds']:.2f}", t_inf_ms=_ms(t_inf))
    row.update({k: f"{v:.6f}" for k, v in r["diversity"].items()})
    return row


def empty_object_row(method: str, code: str, t_inf: float | None = None) -> dict:
    """A method that returned no grasps for the object: zero grasps, zero diversity."""
    return dict(method=method, object=code, n_grasps=0, q1="", pen_cm="", hand_depth_cm="", success_any="", success_all="",
                sim_seconds="0.00", t_inf_ms=_ms(t_inf), **dict.fromkeys(DIVERSITY_KEYS, f"{0:.6f}"))
