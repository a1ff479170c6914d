"""The summary of a run, computed from its tables alone (``grasps.csv``, ``objects.csv``).

One row per method (:data:`SUMMARY_COLUMNS`; percentages 0-100):

- ``q1``: mean Q1 over the method's grasps (an invalid grasp counts as 0);
- ``pen_cm``: mean Pen over its valid grasps (invalid ones have no Pen);
- ``hand_depth_cm``: mean depth of the hand inside the object over its valid grasps
  (the side Pen does not see: :mod:`sim_eval.metrics.penetration`);
- ``eta_np``: % of grasps with Pen < 0.5 cm and hand depth < 0.5 cm (an invalid grasp
  is penetrating);
- ``eta_tb``: % of grasps with Q1 > 0;
- ``success_any`` / ``success_all``: % held in >= 1 / all 6 directions;
- ``delta_t`` / ``delta_r`` / ``delta_q``: per-object occupancies, averaged over the
  method's objects (an object with no grasps counts, with 0);
- ``n_objects``: the method's object rows; ``n_grasps``: its grasp rows;
- ``margin_g_median``: the median over the method's grasps of ``grasps.csv``'s
  ``margin_g``, each grasp's stability margin (its smallest over the six directions, in
  multiples of the protocol's load: :mod:`sim_eval.physics.margin`); blank unless the
  run was made with ``bench run --margin``;
- ``q1_auc``: the ROC AUC of Q1 against ``success_all`` over the method's grasps
  (:func:`sim_eval.metrics.auc.roc_auc`: 1 = every held grasp has a higher Q1 than every
  dropped one, 0.5 = no information); blank when the method's grasps are all held or all
  dropped. Every grasp counts, those stopped at the penetration gate too (their Q1 is 0
  and they fail), which flatters Q1; ``bench report`` also shows the AUC over the
  simulated grasps only;
- ``margin_auc``: the same for ``margin_g`` (blank without ``--margin``). Since ``k = 1``
  is the hold test itself, ``margin_g >= 1`` exactly where ``success_all``: 1 whenever
  defined, a check that the margin and the verdict agree, not a finding;
- ``t_inf_ms``: the median over the timed objects of the method's batch-1 inference time
  (``objects.csv``'s ``t_inf_ms``; see :mod:`bench.run`); blank when none was timed.
  Wall time on the run's machine: compare it only between rows of one run.

``summary.md`` (:func:`summary_markdown`) shows the rows in the paper's Table 1 layout:
Q1, η_np, η_tb, η_success (= ``success_any``), success_all, Pen, δt, δr, δq, T_inf,
rounded as the paper rounds (Q1 and Pen to 3 decimals, percentages and T_inf to 1).

:data:`POOLED_OVER` says how each metric pools its objects: a mean over the method's
grasps (an object weighs as many grasps as it has) or over its objects (each weighs one).
It is what lets :mod:`bench.bootstrap` resample objects without a second definition of any
aggregate. With a bootstrap (``bench run --bootstrap N``), a row also holds ``<metric>_lo``
and ``<metric>_hi``; :func:`write_summary` then appends those columns (after
:data:`SUMMARY_COLUMNS`, in :data:`METRICS` order) and :func:`summary_markdown` shows
``value [lo, hi]``. Rows without them are written exactly as before.

:data:`HIGHER_IS_BETTER` says which way each metric improves (for leaderboards and
regression checks).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from sim_eval.metrics.auc import roc_auc
from sim_eval.metrics.penetration import eta_np, eta_tb

__all__ = ["SUMMARY_COLUMNS", "METRICS", "JUDGE_COLUMNS", "HIGHER_IS_BETTER", "TABLE1", "POOLED_OVER", "summarise",
           "read_tables",
           "summarise_run", "interval_columns", "write_summary", "summary_markdown", "write_summary_md",
           "run_title"]

METRICS = ["q1", "pen_cm", "hand_depth_cm", "eta_np", "eta_tb", "success_any", "success_all", "delta_t", "delta_r",
           "delta_q"]
#: how the judge relates to itself and to Q1 (no band in the gate: see the module doc)
JUDGE_COLUMNS = ["margin_g_median", "q1_auc", "margin_auc"]
SUMMARY_COLUMNS = ["method", "protocol", "n_objects", "n_grasps"] + METRICS + JUDGE_COLUMNS + ["t_inf_ms"]
HIGHER_IS_BETTER = ({m: m not in ("pen_cm", "hand_depth_cm") for m in METRICS} | dict.fromkeys(JUDGE_COLUMNS, True)
                    | {"t_inf_ms": False})
#: summary.md: (column, header, decimals), the paper's Table 1 order
TABLE1 = [("q1", "Q1 ↑", 3), ("eta_np", "η_np (%) ↑", 1), ("eta_tb", "η_tb (%) ↑", 1),
          ("success_any", "η_success (%) ↑", 1), ("success_all", "success_all (%) ↑", 1), ("pen_cm", "Pen (cm) ↓", 3),
          ("delta_t", "δt (%) ↑", 1), ("delta_r", "δr (%) ↑", 1), ("delta_q", "δq (%) ↑", 1),
          ("t_inf_ms", "T_inf (ms) ↓", 1)]
#: how :func:`summarise` pools a method's objects into each metric: ``"grasps"``, a mean
#: over all its grasps (each object weighs its grasp count; an object without grasps adds
#: nothing), or ``"objects"``, a mean over its object rows (each weighs one). Pen and hand
#: depth (means over the valid grasps only) are not listed: nothing resamples them yet.
#: tests/test_bootstrap.py checks this against summarise on resampled tables.
POOLED_OVER = dict.fromkeys(("q1", "eta_np", "eta_tb", "success_any", "success_all"), "grasps") | dict.fromkeys(
    ("delta_t", "delta_r", "delta_q"), "objects")


def summarise(grasps: pd.DataFrame, objects: pd.DataFrame, *, protocol: str,
              methods: list[str] | None = None) -> list[dict]:
    """Summary rows from the two tables (columns as :mod:`bench.tables` writes them),
    in ``methods`` order (default: order of first appearance in ``objects``)."""
    methods = methods or list(dict.fromkeys(objects["method"]))
    rows = []
    for m in methods:
        g = grasps[grasps["method"] == m]
        o = objects[objects["method"] == m]
        if not len(o):
            continue
        q = g["q1"].to_numpy(np.float64)
        pen = g["pen_cm"].to_numpy(np.float64)
        depth = g["hand_depth_cm"].to_numpy(np.float64)
        row = dict(method=m, protocol=protocol, n_objects=len(o), n_grasps=len(g))
        if len(g):
            row.update(q1=q.mean(), pen_cm=np.nanmean(pen) if np.isfinite(pen).any() else np.nan,
                       hand_depth_cm=np.nanmean(depth) if np.isfinite(depth).any() else np.nan,
                       eta_np=eta_np(pen, depth), eta_tb=eta_tb(q),
                       success_any=100 * g["success_any"].to_numpy(np.float64).mean(),
                       success_all=100 * g["success_all"].to_numpy(np.float64).mean())
        else:
            row.update(q1=np.nan, pen_cm=np.nan, hand_depth_cm=np.nan, eta_np=np.nan, eta_tb=np.nan, success_any=np.nan,
                       success_all=np.nan)
        for k in ("delta_t", "delta_r", "delta_q"):
            row[k] = o[k].to_numpy(np.float64).mean()
        row.update(_judge_columns(g))
        t = o["t_inf_ms"].to_numpy(np.float64) if "t_inf_ms" in o else np.array([])  # older runs lack it
        row["t_inf_ms"] = float(np.median(t[np.isfinite(t)])) if np.isfinite(t).any() else np.nan
        rows.append(row)
    return rows


def _judge_columns(g: pd.DataFrame) -> dict:
    """:data:`JUDGE_COLUMNS` of one method's grasp rows ``g`` (NaN where undefined; a
    table without ``margin_g``, from before the column existed, has no margin)."""
    held = g["success_all"].to_numpy(np.float64) > 0.5  # (N,)
    margin = g["margin_g"].to_numpy(np.float64) if "margin_g" in g else np.full(len(g), np.nan)  # (N,)
    finite = margin[np.isfinite(margin)]
    return dict(margin_g_median=float(np.median(finite)) if len(finite) else np.nan,
                q1_auc=roc_auc(g["q1"].to_numpy(np.float64), held) if len(g) else np.nan,
                margin_auc=roc_auc(margin, held) if len(g) else np.nan)


def read_tables(out: str | Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``(grasps, objects)``: ``out/grasps.csv`` and ``out/objects.csv`` as every reader reads them."""
    out = Path(out)
    grasps = pd.read_csv(out / "grasps.csv", keep_default_na=False, na_values=["nan", ""])
    objects = pd.read_csv(out / "objects.csv", keep_default_na=False, na_values=["nan", ""])
    return grasps, objects


def summarise_run(out: str | Path, *, protocol: str, methods: list[str] | None = None) -> list[dict]:
    """:func:`summarise` of ``out/grasps.csv`` and ``out/objects.csv``."""
    grasps, objects = read_tables(out)
    return summarise(grasps, objects, protocol=protocol, methods=methods)


def interval_columns(rows: list[dict]) -> list[str]:
    """The ``<metric>_lo``, ``<metric>_hi`` columns the rows carry, in :data:`METRICS` order."""
    keys = set().union(*rows) if rows else set()
    return [f"{m}_{end}" for m in METRICS if f"{m}_lo" in keys for end in ("lo", "hi")]


def write_summary(path: str | Path, rows: list[dict]) -> None:
    """``summary.csv``: floats with 4 decimals; :data:`SUMMARY_COLUMNS`, then the rows'
    interval columns if they have any (:func:`interval_columns`)."""
    from bench.journal import atomic_write_text

    frame = pd.DataFrame(rows, columns=SUMMARY_COLUMNS + interval_columns(rows))
    atomic_write_text(Path(path), frame.to_csv(index=False, float_format="%.4f", lineterminator="\n"))


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and not np.isfinite(v))


def _cell(r: dict, key: str, nd: int) -> str:
    """One metric of row ``r``: ``-`` when missing; ``value [lo, hi]`` when the row has the
    metric's interval; bold when ``<key>_vs_best`` is ``best``, `` ≈`` after it when
    ``inside`` (:mod:`bench.leaderboard`'s marks)."""
    v = r.get(key)
    if _missing(v):
        return "-"
    mark = r.get(f"{key}_vs_best")
    text = f"**{float(v):.{nd}f}**" if mark == "best" else f"{float(v):.{nd}f}"
    lo, hi = r.get(f"{key}_lo"), r.get(f"{key}_hi")
    if not (_missing(lo) or _missing(hi)):
        text += f" [{float(lo):.{nd}f}, {float(hi):.{nd}f}]"
    return text + (" ≈" if mark == "inside" else "")


def summary_markdown(rows: list[dict], *, title: str | None = None, note: str | None = None) -> str:
    """The rows as a Markdown table in :data:`TABLE1`'s layout (``-`` for a missing value;
    intervals and marks: :func:`_cell`); ``note``: a paragraph after the table."""
    lines = [f"**{title}**", ""] if title else []
    lines.append("| method | objects | grasps | " + " | ".join(h for _, h, _ in TABLE1) + " |")
    lines.append("|---|---:|---:|" + "---:|" * len(TABLE1))
    for r in rows:
        lines.append(f"| {r['method']} | {r['n_objects']} | {r['n_grasps']} | "
                     + " | ".join(_cell(r, k, nd) for k, _, nd in TABLE1) + " |")
    if note:
        lines += ["", note]
    return "\n".join(lines) + "\n"


def write_summary_md(path: str | Path, rows: list[dict], *, title: str | None = None, note: str | None = None) -> None:
    """``summary.md``: :func:`summary_markdown`."""
    from bench.journal import atomic_write_text

    atomic_write_text(Path(path), summary_markdown(rows, title=title, note=note))


def run_title(dataset: str, protocol: str, n_objects: int) -> str:
    """``summary.md``'s title: ``mini:test, protocol dexgraspnet, 3 objects``."""
    return f"{dataset}, protocol {protocol}, {n_objects} objects"
