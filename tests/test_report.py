"""[report] ``bench report``: the HTML page, its figures, the ROC/AUC, and a real browser.

The fixture run is the committed CI reference (results/reference/ci): 9 methods on 3
objects, whose grasps.csv holds held, failed and gated grasps.
"""
from __future__ import annotations

import base64
import io
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.report.data import load_runs, outcome_counts
from sim_eval.metrics.auc import roc_auc, roc_curve
from dgtr.errors import DataError, UsageError

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "results" / "reference" / "ci"


def test_roc_curve_area_is_the_auc():
    rng = np.random.default_rng(0)
    y = rng.random(300) < 0.4
    s = np.round(rng.normal(size=300) + y, 1)  # rounded: many ties
    fpr, tpr = roc_curve(s, y)
    assert fpr[0] == tpr[0] == 0 and fpr[-1] == tpr[-1] == 1
    assert np.all(np.diff(fpr) >= 0) and np.all(np.diff(tpr) >= 0)
    assert np.trapezoid(tpr, fpr) == pytest.approx(roc_auc(s, y), abs=1e-12)


def test_outcome_counts():
    held = {f"held_{d}": v for d, v in zip(("+x", "-x", "+y", "-y", "+z", "-z"), np.array(
        [[1] * 6, [1, 0, 1, 1, 1, 1], [0] * 6, [0] * 6, [0] * 6]).T)}
    g = pd.DataFrame(held | {"reason": ["", "slipped", "slipped", "penetration", np.nan]})
    c = outcome_counts(g)
    assert (c["held 6/6"], c["held in some"], c["slipped"], c["penetration"], c["unknown"]) == (1, 1, 1, 1, 1)
    assert sum(c.values()) == len(g)


def test_load_runs_refuses_missing_and_unfinished(tmp_path):
    with pytest.raises(UsageError, match="no such run folder"):
        load_runs([tmp_path / "nope"])
    with pytest.raises(UsageError, match="at least one"):
        load_runs([])
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "grasps.csv").write_text("method\n")
    with pytest.raises(DataError, match="missing summary.csv"):
        load_runs([tmp_path / "half"])


def test_two_runs_keep_their_methods_apart():
    runs = load_runs([RUN, RUN])
    assert runs[0].name == "ci" and runs[1].name == "ci-2"
    assert runs[0].keys["dgtr"] == "ci/dgtr" and runs[1].keys["dgtr"] == "ci-2/dgtr"


def _images(page: str) -> list:
    from PIL import Image

    return [Image.open(io.BytesIO(base64.b64decode(b))) for b in re.findall(r'src="data:image/png;base64,([^"]+)"',
                                                                          page)]


@pytest.fixture(scope="module")
def report_page():
    from bench.report import build_report

    out = Path(tempfile.mkdtemp()) / "report.html"
    build_report([RUN], out, gallery_methods=["dgtr"], gallery_objects=1, per_object=2, tile_size=64)
    return out


def test_report_page_holds_every_section_offline(report_page):
    page = report_page.read_text()
    summary = pd.read_csv(RUN / "summary.csv")
    for m in summary["method"]:
        assert f"<td>{m}</td>" in page
    for h in ("Summary", "Quality against diversity", "Success per gravity direction", "Q1 and physics",
              "Why grasps failed"):
        assert f"<h2>{h}</h2>" in page
    # offline: nothing is fetched
    assert not re.search(r'(src|href)="(https?:)?//', page) and "<link" not in page
    images = _images(page)
    # scatter, directions, ROC of Q1 over all and over simulated grasps, failures; the gallery's one grid
    assert len(images) == 6 and "<h3>dgtr: proc-bowl-100</h3>" in page
    assert images[-1].size[0] >= 2 * 64  # two tiles side by side
    for im in images:
        a = np.asarray(im.convert("RGB"), dtype=np.float64)
        assert min(a.shape[:2]) > 64 and a.std() > 5  # drawn, not blank
    # the table's AUC is the one of grasps.csv (gt on the simulated grasps, an independent recomputation)
    g = pd.read_csv(RUN / "grasps.csv", keep_default_na=False)
    g = g[(g["method"] == "gt") & ~g["reason"].isin(["penetration", "invalid_input", "budget"])]
    ranks = pd.Series(g["q1"].to_numpy()).rank().to_numpy()
    pos = g["success_all"].to_numpy() == 1
    auc = (ranks[pos].sum() - pos.sum() * (pos.sum() + 1) / 2) / (pos.sum() * (~pos).sum())
    header = re.findall(r"<th>([^<]*)</th>", re.search(r"<tr><th>method</th>.*?</tr>", page).group(0))
    row = re.findall(r"<td[^>]*>([^<]*)</td>", re.search(r"<tr><td>gt</td>.*?</tr>", page).group(0))
    assert row[header.index("AUC of Q1 (simulated) ↑")] == f"{auc:.2f}"


def test_report_without_gallery(tmp_path):
    from bench.report import build_report

    page = build_report([RUN], tmp_path / "r.html", gallery=False).read_text()
    assert len(_images(page)) == 5 and "<h2>Gallery</h2>" not in page


def test_bench_report_cli_errors(tmp_path):
    r = subprocess.run([sys.executable, "-m", "bench", "report", str(tmp_path / "missing")], capture_output=True,
                       text=True, cwd=ROOT)
    assert r.returncode == 2 and "no such run folder" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "bench", "report", str(RUN), "--per-object", "0", "--out",
                        str(tmp_path / "r.html")], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and "--per-object" in r.stderr


def test_report_renders_in_a_real_browser(report_page, tmp_path, headless_browser):
    exe, flags = headless_browser
    url = report_page.as_uri()
    dom = subprocess.run([exe, *flags, "--dump-dom", url], capture_output=True, text=True, timeout=120).stdout
    body = re.search(r"<body[^>]*>", dom).group(0)
    n = int(re.search(r'data-images="(\d+)"', body).group(1))
    loaded = int(re.search(r'data-images-loaded="(\d+)"', body).group(1))
    assert n == 6 and loaded == n  # every embedded image decoded in the browser
    shot = tmp_path / "shot.png"
    subprocess.run([exe, *flags, "--window-size=1000,1400", f"--screenshot={shot}", url], capture_output=True,
                   timeout=120)
    from PIL import Image

    a = np.asarray(Image.open(shot).convert("RGB"), dtype=np.float64)
    assert a.shape[:2] == (1400, 1000) and a.std() > 10  # the page painted text and figures
