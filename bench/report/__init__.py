"""``bench report``: one self-contained HTML page for one or more ``bench run`` folders.

    bench report results/reference/mini_test --out report.html

The page (:func:`build_report`) works offline: every picture is a PNG embedded as a
``data:`` URI, no script or style is fetched. Its sections, all computed from the run
folders' own tables (``summary.csv``, ``grasps.csv``, ``objects.csv``, ``manifest.json``):

1. the summary table (each run's ``summary.csv``, the paper's Table 1 columns);
2. quality against diversity: success_all against the mean of δt, δr, δq, one point per
   method (per object, faint);
3. success per gravity direction, per method;
4. Q1 (and the stability margin, when the run computed it) against simulated success:
   the ROC curve and its AUC per method (:mod:`sim_eval.metrics.auc`), over all grasps
   and over the simulated ones;
5. why grasps failed: each method's grasps by outcome (held 6/6, held in some, and the
   judge's reason for the rest);
6. a gallery of single grasps (:func:`bench.render.render_grid`); where a run's
   predictions or objects cannot be found, the page says so in the gallery's place
   (``--no-gallery`` leaves it out).

:mod:`bench.report.data` reads the runs, :mod:`bench.report.plots` draws the figures,
:mod:`bench.report.page` writes the HTML; the command line is :mod:`bench.commands.report`.
"""
from __future__ import annotations

from bench.report.page import build_report

__all__ = ["build_report"]
