"""The report's figures, each drawn with matplotlib (Agg) and returned as PNG bytes.

Every function takes the loaded runs (:func:`bench.report.data.load_runs`) and draws one
figure over all their methods; a method keeps one colour in every figure
(:func:`method_colours`). Nothing here computes a metric that the tables do not hold,
except the ROC curves (:mod:`sim_eval.metrics.auc`), which come from ``grasps.csv``.
"""
from __future__ import annotations

import io

import numpy as np

from bench.render.outcome import COLOURS
from bench.report.data import OUTCOME_ORDER, RunTables, direction_success, outcome_counts
from sim_eval.metrics.auc import roc_auc, roc_curve
from sim_eval.physics.protocol import DIRECTION_NAMES

__all__ = ["method_colours", "quality_diversity", "direction_bars", "roc_figure", "failure_bars", "SCORES"]

#: scores whose ROC against success_all the report draws: (grasps.csv column, label)
SCORES = (("q1", "Q1"), ("margin_g", "stability margin"))
#: the gallery's tile colours (:data:`bench.render.outcome.COLOURS`), the held-nowhere
#: reasons in shades of its red
_OUTCOME_COLOURS = {"held 6/6": COLOURS["held"], "held in some": COLOURS["some"], "slipped": COLOURS["none"],
                    "lost_contact": "#fc8d59", "unstable": "#fdae61", "penetration": COLOURS["penetration"],
                    "invalid_input": COLOURS["invalid_input"], "budget": COLOURS["budget"]}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    _pyplot().close(fig)
    return buf.getvalue()


def _methods(runs: list[RunTables]) -> list[tuple[RunTables, str, str]]:
    """``(run, label, key)`` for every method of every run, in order."""
    return [(r, m, r.keys[m]) for r in runs for m in r.methods]


def method_colours(runs: list[RunTables]) -> dict[str, str]:
    """Method key -> a hex colour (tab10, then tab20 when there are more than ten)."""
    import matplotlib

    keys = [k for _, _, k in _methods(runs)]
    cmap = matplotlib.colormaps["tab10" if len(keys) <= 10 else "tab20"]
    return {k: matplotlib.colors.to_hex(cmap(i % cmap.N)) for i, k in enumerate(keys)}


def _method_grasps(run: RunTables, label: str):
    return run.grasps[run.grasps["method"] == label]


def quality_diversity(runs: list[RunTables]) -> bytes:
    """success_all (%) against diversity (the mean of δt, δr, δq, %): a large point per
    method (its summary row), small faint points per object (``objects.csv``)."""
    plt = _pyplot()
    colours = method_colours(runs)
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for run, label, key in _methods(runs):
        o = run.objects[run.objects["method"] == label]
        div_o = o[["delta_t", "delta_r", "delta_q"]].to_numpy(np.float64).mean(1)
        ax.scatter(div_o, o["success_all"].to_numpy(np.float64), s=12, alpha=0.25, color=colours[key], linewidths=0)
        s = run.summary[run.summary["method"] == label].iloc[0]
        div = float(np.mean([s["delta_t"], s["delta_r"], s["delta_q"]]))
        ax.scatter([div], [s["success_all"]], s=70, color=colours[key], edgecolors="black", linewidths=0.6,
                   label=key, zorder=3)
        ax.annotate(key, (div, s["success_all"]), xytext=(5, 4), textcoords="offset points", fontsize=8)
    ax.set_xlabel("diversity: mean of δt, δr, δq (%)")
    ax.set_ylabel("success_all (%)")
    ax.set_xlim(-2, 102)
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.set_title("quality against diversity (large: method; small: its objects)", fontsize=10)
    return _png(fig)


def direction_bars(runs: list[RunTables]) -> bytes:
    """% held per gravity direction, one group of bars per direction, one bar per method."""
    plt = _pyplot()
    colours = method_colours(runs)
    items = _methods(runs)
    fig, ax = plt.subplots(figsize=(max(6.4, 0.18 * len(items) * 6 + 2), 4.2))
    width = 0.8 / max(len(items), 1)
    x = np.arange(len(DIRECTION_NAMES))
    for i, (run, label, key) in enumerate(items):
        ax.bar(x - 0.4 + (i + 0.5) * width, direction_success(_method_grasps(run, label)), width,
               color=colours[key], label=key)
    ax.set_xticks(x, [f"gravity {d}" for d in DIRECTION_NAMES])
    ax.set_ylabel("held (%)")
    ax.set_ylim(0, 105)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, ncol=min(len(items), 5), loc="upper center", bbox_to_anchor=(0.5, -0.1))
    ax.set_title("success per gravity direction", fontsize=10)
    return _png(fig)


#: grasps the judge did not simulate (their Q1 is 0 by definition, their success 0)
NOT_SIMULATED = ("penetration", "invalid_input", "budget")


def roc_figure(runs: list[RunTables], column: str, name: str, *,
               simulated_only: bool = False) -> tuple[bytes | None, dict[str, float]]:
    """The ROC curve of ``column`` (a ``grasps.csv`` score) against success_all, one curve
    per method with both outcomes and some finite score; ``simulated_only`` leaves out the
    grasps stopped before simulation (:data:`NOT_SIMULATED`), whose score says nothing of
    physics. Returns ``(png or None when no method has a curve, {method key: AUC (NaN
    where undefined)})``."""
    plt = _pyplot()
    colours = method_colours(runs)
    aucs: dict[str, float] = {}
    fig, ax = plt.subplots(figsize=(5.2, 5.0))
    drawn = 0
    for run, label, key in _methods(runs):
        g = _method_grasps(run, label)
        if simulated_only:
            g = g[~g["reason"].fillna("").isin(NOT_SIMULATED)]
        if column not in g:
            aucs[key] = float("nan")
            continue
        scores, success = g[column].to_numpy(np.float64), g["success_all"].to_numpy(np.int64)
        aucs[key] = roc_auc(scores, success)
        fpr, tpr = roc_curve(scores, success)
        if len(fpr):
            ax.plot(fpr, tpr, color=colours[key], label=f"{key} (AUC {aucs[key]:.2f})", lw=1.4)
            drawn += 1
    if not drawn:
        plt.close(fig)
        return None, aucs
    ax.plot([0, 1], [0, 1], color="grey", lw=0.8, ls="--")
    ax.set_xlabel("false-positive rate (failed grasps scored above the threshold)")
    ax.set_ylabel("true-positive rate (held grasps)")
    which = "simulated grasps only" if simulated_only else "all grasps"
    ax.set_title(f"{name} against simulated success (held 6/6), {which}", fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_aspect("equal")
    return _png(fig), aucs


def failure_bars(runs: list[RunTables]) -> bytes:
    """Each method's grasps as one stacked bar (% of its grasps) by outcome
    (:func:`bench.report.data.outcome_counts`)."""
    plt = _pyplot()
    items = _methods(runs)
    counts = [outcome_counts(_method_grasps(r, m)) for r, m, _ in items]
    kinds = list(OUTCOME_ORDER) + sorted({k for c in counts for k in c} - set(OUTCOME_ORDER))
    fig, ax = plt.subplots(figsize=(6.8, 0.42 * len(items) + 1.6))
    left = np.zeros(len(items))
    for k in kinds:
        share = np.array([100 * c.get(k, 0) / max(sum(c.values()), 1) for c in counts])
        if share.any():
            ax.barh(np.arange(len(items)), share, left=left, color=_OUTCOME_COLOURS.get(k, "#999999"), label=k)
        left += share
    ax.set_yticks(np.arange(len(items)), [k for _, _, k in items])
    ax.invert_yaxis()
    ax.set_xlim(0, 100)
    ax.set_xlabel("% of the method's grasps")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax.set_title("outcome of every grasp (failures by the judge's first reason)", fontsize=10)
    return _png(fig)
