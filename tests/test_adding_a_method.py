"""docs/adding-a-method.md, followed step by step: its code (read from the page) in one
folder, one entry-point registration, then `bench train`, `bench ship` and `bench run`
with the new method by its name alone."""
from __future__ import annotations

import csv
import re
from pathlib import Path

import pytest
import torch

from bench.cli import main

DOC = Path(__file__).resolve().parents[1] / "docs" / "adding-a-method.md"


def doc_blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", DOC.read_text(), flags=re.S)


@pytest.fixture()
def centroid(tmp_path, monkeypatch):
    """The page's folder as an importable package, registered the way the page says
    (an entry point of an installed distribution, here a dist-info folder on sys.path)."""
    code = doc_blocks("python")[0]
    (tmp_path / "centroid_pkg").mkdir()
    (tmp_path / "centroid_pkg" / "__init__.py").write_text(code)
    toml = doc_blocks("toml")[0]
    name, target = re.search(r'^(\w+) = "([\w.:]+)"$', toml, flags=re.M).groups()
    assert (name, target) == ("centroid", "baselines.centroid:CentroidMethod")
    dist = tmp_path / "centroid_pkg-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: centroid-pkg\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[dgtr_bench.methods]\n{name} = centroid_pkg:CentroidMethod\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    return code


def test_the_name_is_written_once(centroid):
    """The method's code never spells its name: class names aside, ``centroid`` is only in
    the registration."""
    code = re.sub(r'""".*?"""', "", centroid, flags=re.S)  # docstrings
    code = re.sub(r"\bCentroid[A-Z]\w*", "", code)  # class names
    assert "centroid" not in code.lower()


def test_train_ship_and_run_the_new_method(centroid, fixture3, tmp_path, capsys):
    from dgtr.learning.registry import available_methods, get_method_class, get_recipe

    assert "centroid" in available_methods()
    assert get_recipe("centroid").name == "centroid" and get_method_class("centroid").name == "centroid"
    run = tmp_path / "runs" / "centroid"
    args = ["train", "centroid", "--set", f'train.dataset="dexgraspnet:{fixture3}"', "--set", "train.val_objects=1",
            "--set", "train.steps=40", "--set", "train.batch_size=2", "--set", "train.lr=0.01",
            "--set", "train.eval_every=10", "--set", "train.checkpoint_every=15", "--set", "train.hand_points=64",
            "--out", str(run)]
    assert main(args) == 0
    rows = list(csv.DictReader((run / "losses.csv").open()))
    assert [int(r["step"]) for r in rows] == [10, 20, 30, 40]
    assert float(rows[-1]["loss"]) < float(rows[0]["loss"]) and rows[-1]["val_consistency"]
    # every validated step has its weights (checkpoint_every 15 does not divide 10 or 20), so
    # "best" chooses among all four validation losses
    saved = {int(p.name.split("-")[1]) for p in (run / "checkpoints").iterdir()}
    assert {10, 20, 30, 40} <= saved, saved
    from dgtr.learning.ship import best_step

    losses = {int(r["step"]): float(r["val_loss"]) for r in rows}
    assert best_step(run) == min(losses, key=lambda s: (losses[s], s))
    shipped = tmp_path / "shipped"
    assert main(["ship", "centroid", str(run), "--out", str(shipped), "--step", "best"]) == 0
    out = tmp_path / "bench"
    assert main(["run", "--dataset", f"dexgraspnet:{fixture3}", "--methods", "gt,centroid", "--max-objects", "2",
                 "--method-arg", f"centroid.checkpoint={shipped}", "--method-arg", "centroid.n_grasps=2",
                 "--workers", "1", "--set", "hold_time=0.2", "--out", str(out)]) == 0
    summary = {r["method"]: r for r in csv.DictReader((out / "summary.csv").open())}
    n = int(summary["centroid"]["n_grasps"])  # 2 per (object, scale)
    assert set(summary) == {"gt", "centroid"} and n > 0 and n % 2 == 0
    # the trained network sees the object: two objects, two grasps
    m = get_method_class("centroid")(checkpoint=shipped)
    from dgtr.data.dexgraspnet import DexGraspNetDataset
    from bench.evaluate import observations

    ds = DexGraspNetDataset(fixture3)
    obs = [observations(c, ds.load_object(c), ds.grasps(c).scale[:1], n_points=256)[0] for c in ds.codes[:2]]
    a, b = m.predict(obs, seed=0)
    assert not torch.allclose(a.translation, b.translation)
