"""The report's HTML: one file, every image embedded, nothing fetched (:func:`build_report`)."""
from __future__ import annotations

import base64
import html
import io
import math
from pathlib import Path
from typing import Callable

import numpy as np

from bench.report import plots
from bench.report.data import RunTables, load_runs
from bench.summary import TABLE1

__all__ = ["build_report", "png_of_array"]

_STYLE = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:1.5em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;font-size:13px;margin:.5em 0 1em}th,td{border:1px solid #ccc;padding:3px 7px}
td.n{text-align:right;font-variant-numeric:tabular-nums}th{background:#f3f3f3}img{max-width:100%}
.meta{color:#555;font-size:12px}figure{margin:1em 0}figcaption{font-size:13px;color:#444}h3{margin-bottom:.2em}"""
#: counts the images that decoded; the browser test reads the two attributes
_IMAGE_CHECK = """window.addEventListener('load',function(){var im=document.images,ok=0;
for(var i=0;i<im.length;i++){if(im[i].complete&&im[i].naturalWidth>0){ok++;}}
document.body.setAttribute('data-images',String(im.length));document.body.setAttribute('data-images-loaded',String(ok));});"""
#: the summary table's columns: summary.md's (the paper's Table 1 layout) with the counts
#: first and the stability margin before T_inf
_COLUMNS = ([("n_objects", "objects", 0), ("n_grasps", "grasps", 0)] + [c for c in TABLE1 if c[0] != "t_inf_ms"]
            + [("margin_g_median", "margin (g) ↑", 2)] + [c for c in TABLE1 if c[0] == "t_inf_ms"])


def png_of_array(image: np.ndarray) -> bytes:
    """``image (H, W, 3)`` uint8 -> PNG bytes."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def _figure(png: bytes, caption: str) -> str:
    return f"<figure>{_img(png, caption)}<figcaption>{html.escape(caption)}</figcaption></figure>"


def _cell(v, nd: int) -> str:
    if v is None:
        return "-"
    try:
        x = float(v)
    except (TypeError, ValueError):
        return html.escape(str(v))
    return "-" if math.isnan(x) else f"{x:.{nd}f}"


def _summary_table(runs: list[RunTables], aucs: dict[str, dict[str, float]]) -> str:
    cols = [c for c in _COLUMNS if any(c[0] in r.summary for r in runs)]
    head = "".join(f"<th>{html.escape(h)}</th>" for _, h, _ in cols)
    auc_head = "".join(f"<th>AUC of {html.escape(n)} ↑</th>" for n in aucs)
    rows = []
    for r in runs:
        for _, s in r.summary.iterrows():
            key = r.keys[s["method"]]
            cells = "".join(f'<td class="n">{_cell(s.get(c), nd)}</td>' for c, _, nd in cols)
            cells += "".join(f'<td class="n">{_cell(a.get(key, float("nan")), 2)}</td>' for a in aucs.values())
            rows.append(f"<tr><td>{html.escape(key)}</td>{cells}</tr>")
    return f"<table><tr><th>method</th>{head}{auc_head}</tr>{''.join(rows)}</table>"


def _meta(run: RunTables) -> str:
    m = run.manifest
    proto = m.get("protocol", {}).get("name", "?")
    cmd = " ".join(Path(m["command"][0]).name if i == 0 else a for i, a in enumerate(m.get("command", [])))
    return (f'<p class="meta"><b>{html.escape(run.name)}</b> ({html.escape(str(run.path))}): dataset '
            f"{html.escape(str(m.get('dataset', '?')))}, {len(m.get('objects', []))} objects, protocol "
            f"{html.escape(proto)}, seed {m.get('seed', '?')}, commit {html.escape(str(m.get('git_commit', '?')))}, "
            f"finished {html.escape(str(m.get('finished', '?')))} after {float(m.get('seconds', float('nan'))):.0f} s"
            f"<br><code>{html.escape(cmd)}</code></p>")


def _gallery(runs: list[RunTables], *, objects: int, per_object: int, size: int, backend: str,
             methods: list[str] | None, log: Callable[[str], None]) -> str:
    from bench.render import render_grid
    from dgtr.errors import DataError

    parts = []
    for r in runs:
        for label in r.methods:
            if methods is not None and label not in methods:
                continue
            codes = list(dict.fromkeys(r.grasps.loc[r.grasps["method"] == label, "object"]))[:objects]
            for code in codes:
                log(f"gallery: {r.keys[label]} on {code}")
                try:
                    grid = render_grid(r.path, method=label, code=code, per_object=per_object, size=size,
                                       backend=backend)
                except DataError as e:  # no predictions or no dataset beside this run: said on the page
                    log(f"gallery: {r.keys[label]} on {code} skipped: {e}")
                    parts.append(f"<p>Gallery of {html.escape(r.keys[label])} on {html.escape(code)} skipped: "
                                 f"{html.escape(str(e))}</p>")
                    continue
                parts.append(f"<h3>{html.escape(r.keys[label])}: {html.escape(code)}</h3>"
                             + _img(png_of_array(grid), f"{r.keys[label]} grasps on {code}"))
    return "".join(parts)


def build_report(run_dirs, out: str | Path, *, gallery: bool = True, gallery_objects: int = 2, per_object: int = 8,
                 tile_size: int = 200, backend: str = "auto", gallery_methods: list[str] | None = None,
                 log: Callable[[str], None] | None = None) -> Path:
    """Write the report of ``run_dirs`` (finished ``bench run`` folders) to ``out`` (an
    ``.html`` file) and return its path. ``gallery``: render single-grasp grids of the
    first ``gallery_objects`` objects of each method in ``gallery_methods`` (default all),
    ``per_object`` tiles of ``tile_size`` px each, with :func:`bench.render.render_grid`'s
    ``backend``. ``log(line)``: progress."""
    from bench.journal import atomic_write_text

    log = log or (lambda line: None)
    runs = load_runs(run_dirs)
    log(f"report of {len(runs)} run(s): {sum(len(r.methods) for r in runs)} methods")
    rocs, aucs = [], {}
    for column, name in plots.SCORES:
        for simulated in (False, True):
            png, auc = plots.roc_figure(runs, column, name, simulated_only=simulated)
            if png is not None:
                which = "simulated" if simulated else "all"
                rocs.append(_figure(png, f"ROC of {name} against success_all over {which} grasps "
                                         f"(AUC in the legend and the table)"))
                aucs[f"{name} ({which})"] = auc
    body = ["<h1>dgtr-bench report</h1>", *(_meta(r) for r in runs), "<h2>Summary</h2>", _summary_table(runs, aucs),
            "<h2>Quality against diversity</h2>",
            _figure(plots.quality_diversity(runs), "success_all against the mean of δt, δr, δq"),
            "<h2>Success per gravity direction</h2>",
            _figure(plots.direction_bars(runs), "% of each method's grasps held with gravity along each axis"),
            "<h2>Q1 and physics</h2>",
            "<p>Over all grasps, a grasp stopped at the penetration gate has Q1 = 0 and fails, which "
            "makes Q1 look predictive; the simulated-only curves leave those grasps out. The stability margin's "
            "AUC (runs made with <code>bench run --margin</code>) is 1 by construction: a direction's margin is "
            "at least 1 g exactly when it held.</p>", *(rocs or ["<p>No method has both held and failed grasps with a score.</p>"]),
            "<h2>Why grasps failed</h2>",
            _figure(plots.failure_bars(runs), "each method's grasps by outcome; failures by the judge's reason")]
    if gallery:
        body += ["<h2>Gallery</h2>",
                 "<p>One grasp per tile, coloured and labelled by its outcome in the run's grasps.csv.</p>",
                 _gallery(runs, objects=gallery_objects, per_object=per_object, size=tile_size, backend=backend,
                          methods=gallery_methods, log=log)]
    page = (f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>dgtr-bench report</title>"
            f"<style>{_STYLE}</style><script>{_IMAGE_CHECK}</script></head><body>{''.join(body)}</body></html>\n")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, page)
    log(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return out
