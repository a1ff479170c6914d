"""DSMT training (dgtr.model.dsmt through dgtr.learning.trainer): config, schedule, static matching, resume, the CLI,
the method."""
from __future__ import annotations

import csv
import json

import pytest
import torch

from dgtr.data.fixture import make_fixture
from dgtr.errors import UsageError
from dgtr.model.config import TrainConfig
from dgtr.learning.registry import get_recipe
from dgtr.learning.trainer import Trainer as _Trainer
from dgtr.learning.trainer import evenly_spaced, split_by_object
from dgtr.model.dsmt import rotate_batch

TINY_MODEL = ["model.n_points=128", "model.sa_centroids=[32, 16, 8]", "model.sa_k=[8, 4, 4]", "model.d_model=32",
              "model.ffn=32", "model.n_heads=2", "model.n_layers=2", "model.n_queries=4", "model.head_hidden=32"]


@pytest.fixture(scope="module")
def fx(tmp_path_factory):
    return make_fixture(tmp_path_factory.mktemp("fx"), grasps_per_object=6)


def Trainer(cfg: TrainConfig, out, **kw) -> _Trainer:
    """The one trainer with DGTR's recipe (DSMT)."""
    return _Trainer(get_recipe("dgtr"), cfg, out, **kw)


def tiny(fx, *extra: str) -> TrainConfig:
    return TrainConfig.default().override(TINY_MODEL + [
        f'train.dataset="dexgraspnet:{fx}"', "train.val_objects=1", "train.n_points=128", "train.batch_size=2",
        "train.dmt_steps=3", "train.smw_steps=2", "train.smpt_steps=2", "train.checkpoint_every=2",
        "train.eval_every=2", *extra])


def test_config_round_trip_and_refusals(tmp_path):
    cfg = TrainConfig.default().override(["train.batch_size=8", "model.n_queries=8", "loss.distance=3"])
    assert cfg.train.batch_size == 8 and cfg.model.n_queries == 8 and cfg.loss.distance == 3.0
    cfg.dump_toml(tmp_path / "c.toml")
    assert TrainConfig.from_toml(tmp_path / "c.toml") == cfg
    for bad, needle in (("train.nope=1", "no 'nope'"), ("nope.x=1", "SECTION.KEY"), ("train.batch_size=-1", "batch_size"),
                        ("train.lr=abc", "lr")):
        with pytest.raises(UsageError, match=needle):
            TrainConfig.default().override([bad])
    (tmp_path / "bad.toml").write_text("[train]\nbatch_size = [\n")
    with pytest.raises(UsageError, match="not valid TOML"):
        TrainConfig.from_toml(tmp_path / "bad.toml")


def test_schedule_split_and_augmentation():
    cfg = TrainConfig.default()
    t = cfg.train
    stages = get_recipe("dgtr").stages(cfg)
    assert [(s.name, s.steps, s.options["matching"]) for s in stages] == [
        ("dmt", t.dmt_steps, "dynamic"), ("smw", t.smw_steps, "static"), ("smpt", t.smpt_steps, "static")]
    codes = [f"o{i:02d}" for i in range(60)]
    train, val = split_by_object(codes, 10)
    assert len(val) == 10 and not set(train) & set(val) and sorted(train + val) == codes
    with pytest.raises(UsageError):
        split_by_object(codes[:3], 3)
    kinds = [f"{k}-{i}" for k in ("a", "b", "c") for i in range(10)]
    sub = evenly_spaced(kinds, 15)
    assert len(set(sub)) == 15 and all(sum(c.startswith(k) for c in sub) == 5 for k in "abc")
    # rotating cloud and grasps together is exact: the palm's pose relative to the points is unchanged
    from dgtr.geometry.rotations import quaternion_to_matrix

    R = quaternion_to_matrix(torch.tensor([[0.3, -0.5, 0.2, 0.7]], dtype=torch.float64))
    t0 = dict(points=torch.randn(10, 3, dtype=torch.float64), translation=torch.randn(2, 3, dtype=torch.float64),
              rotation=quaternion_to_matrix(torch.randn(2, 4, dtype=torch.float64)), joints=torch.zeros(2, 22))
    t1 = rotate_batch([t0], R)[0]
    local0 = (t0["points"][None] - t0["translation"][:, None]) @ t0["rotation"]  # points in the palm frames
    local1 = (t1["points"][None] - t1["translation"][:, None]) @ t1["rotation"]
    assert torch.allclose(local0, local1, atol=1e-12)


def test_a_few_steps_lower_the_loss(fx, tmp_path):
    cfg = tiny(fx, "train.dmt_steps=30", "train.smw_steps=0", "train.smpt_steps=0", "train.lr=0.003",
               "model.dropout=0.0")
    tr = Trainer(cfg, tmp_path / "run", progress=False, log=lambda s: None)
    tr.train_items = tr.train_items[:2]  # overfit two items: one batch
    losses = [tr.train_step()["loss"] for _ in range(30)]
    assert sum(losses[-5:]) / 5 < 0.7 * sum(losses[:5]) / 5, losses


def test_static_matching_uses_the_recorded_assignment(fx, tmp_path):
    tr = Trainer(tiny(fx), tmp_path / "run", progress=False, log=lambda s: None)
    assert [tr.stage_at(s).name for s in range(7)] == ["dmt"] * 3 + ["smw"] * 2 + ["smpt"] * 2
    for _ in range(3):
        tr.train_step()
    assert not tr.matching
    tr.train_step()  # first SMW step: records the matching first
    assert set(tr.matching) == set(tr.train_items)
    rec = {i: (p.clone(), q.clone()) for i, (p, q) in tr.matching.items()}
    items = tr.batch_of(tr.step)
    outputs, targets = tr.recipe.forward(tr, items, step=None)
    given = [rec[i] for i in items]
    used = tr.criteria["smw"](outputs, targets, indices=given)["indices"]
    for (p, q), (p2, q2) in zip(given, used[-1] if isinstance(used, list) and isinstance(used[0], list) else used):
        assert torch.equal(p, p2.cpu()) and torch.equal(q, q2.cpu())


def test_so3_augmentation_only_in_dynamic_matching(fx, tmp_path):
    """Augmented DMT steps see rotated items; the static stages see the items their matching
    was recorded on (issue 23: rotated, the recorded assignment is meaningless)."""
    tr = Trainer(tiny(fx, "train.so3_augment=true", "model.dropout=0.0"), tmp_path / "run", progress=False,
                 log=lambda s: None)
    items = tr.batch_of(0)
    plain = tr.recipe.forward(tr, items, step=None)[1]
    dmt, smw = tr.stage_at(0), tr.stage_at(3)
    assert (dmt.name, smw.name) == ("dmt", "smw")
    tr.recipe.record_matching(tr)
    for stage, rotated in ((dmt, True), (smw, False)):
        seen = []
        real = tr.recipe.forward
        tr.recipe.forward = lambda *a, **kw: seen.append(real(*a, **kw)[1]) or real(*a, **kw)
        try:
            tr.recipe.losses(tr, items, stage=stage, step=3, generator=None, share=slice(None))
        finally:
            del tr.recipe.forward
        same = all(torch.equal(a["points"], b["points"]) for a, b in zip(plain, seen[0]))
        assert same != rotated, stage.name


def test_resume_equals_an_uninterrupted_run(fx, tmp_path):
    cfg = tiny(fx, "train.so3_augment=true")
    full = Trainer(cfg, tmp_path / "a", progress=False, log=lambda s: None)
    full.run()
    part = Trainer(cfg, tmp_path / "b", progress=False, log=lambda s: None)
    part.out.mkdir(parents=True)
    cfg.dump_toml(part.out / "config.toml")
    for _ in range(4):  # past the stage boundary: the recorded matching must survive the restart
        part.train_step()
    part.cpu_seconds = 1000.0  # as if the first part had run that long: a resume carries it over
    part.save()
    again = Trainer(cfg, tmp_path / "b", progress=False, log=lambda s: None)
    again.run()
    assert again.step == full.step == cfg.train.total_steps
    a, b = full.model.state_dict(), again.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    rows = list(csv.DictReader((tmp_path / "a" / "losses.csv").open()))
    assert {"loss", "val_loss", "stage", "lr"} <= set(rows[0]) and rows[-1]["stage"] == "smpt"
    assert any(k.startswith("loss_object_penetration") for k in rows[-1])
    # the training budget's unit: CPU seconds, logged, growing, and carried over a resume
    cpu = [float(r["cpu_seconds"]) for r in rows]
    assert cpu[0] > 0 and all(b >= a for a, b in zip(cpu, cpu[1:]))
    meta_a = json.loads((tmp_path / "a" / "model" / "config.json").read_text())["meta"]
    meta_b = json.loads((tmp_path / "b" / "model" / "config.json").read_text())["meta"]
    assert meta_a["cpu_seconds"] == pytest.approx(cpu[-1], abs=0.11)
    assert meta_b["cpu_seconds"] > 1000.0


def test_bench_train_and_run_dgtr(fx, tmp_path, capsys):
    from bench.cli import main

    out = tmp_path / "train"
    argv = ["train", "dgtr", "--out", str(out)]
    for item in TINY_MODEL + [f'train.dataset="dexgraspnet:{fx}"', "train.val_objects=1", "train.n_points=128",
                              "train.batch_size=2", "train.dmt_steps=2", "train.smw_steps=1", "train.smpt_steps=1"]:
        argv += ["--set", item]
    assert main(argv) == 0
    model = out / "model"
    assert (model / "weights.pt").is_file() and (out / "config.toml").is_file()
    assert json.loads((model / "config.json").read_text())["method"] == "dgtr"
    run = tmp_path / "run"
    assert main(["run", "--dataset", f"dexgraspnet:{fx}", "--methods", "gt,dgtr,star=dgtr", "--max-objects", "1",
                 "--workers", "1", "--set", "hold_time=0.2", "--method-arg", f"dgtr.checkpoint={model}",
                 "--method-arg", "dgtr.tta_steps=2", "--method-arg", f"star.checkpoint={model}",
                 "--method-arg", "star.top_k=2", "--method-arg", "star.tta=False", "--out", str(run)]) == 0
    rows = {r["method"]: r for r in csv.DictReader((run / "summary.csv").open())}
    n_obs = len({r["scale"] for r in csv.DictReader((run / "grasps.csv").open()) if r["method"] == "gt"})
    assert int(rows["dgtr"]["n_grasps"]) == 4 * n_obs  # N = 4 queries per (object, scale)
    assert int(rows["star"]["n_grasps"]) == 2 * n_obs  # DGTR*: the top 2
    # the picture: the same method, judged and drawn headless
    png = tmp_path / "p.png"
    assert main(["picture", "--dataset", f"dexgraspnet:{fx}", "--method", "dgtr", "--method-arg",
                 f"dgtr.checkpoint={model}", "--method-arg", "dgtr.tta_steps=2", "--objects", "1", "--workers", "1",
                 "--set", "hold_time=0.2", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # an unknown TTA option is refused naming the options
    rc = main(["run", "--dataset", f"dexgraspnet:{fx}", "--methods", "dgtr", "--method-arg", f"dgtr.checkpoint={model}",
               "--method-arg", "dgtr.tta_stepz=2", "--out", str(tmp_path / "bad")])
    assert rc == 1 and "tta_steps" in capsys.readouterr().err


def test_bad_checkpoints(fx, tmp_path, capsys):
    from bench.cli import main

    bad = tmp_path / "ckpt"
    bad.mkdir()
    (bad / "config.json").write_text("{")
    (bad / "weights.pt").write_bytes(b"junk")
    rc = main(["run", "--dataset", f"dexgraspnet:{fx}", "--methods", "dgtr", "--method-arg", f"dgtr.checkpoint={bad}",
               "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 1 and err.count("\n") == 1 and "config.json" in err


def test_torchrun_two_gloo_ranks_equal_one_process(fx, tmp_path):
    """``torchrun --nproc_per_node=2`` (gloo, CPU) trains to the single-process weights:
    each rank's share of the batch, its loss scaled by its share of the matched pairs,
    DDP's averaged gradient (no BatchNorm, no dropout: they see per-rank batches)."""
    from conftest import torchrun_train
    from dgtr.learning.checkpoint import load_checkpoint

    cfg = tiny(fx, "model.sa_batch_norm=false", "model.dropout=0.0", "train.batch_size=4", "train.val_objects=0")
    cfg.dump_toml(tmp_path / "c.toml")
    Trainer(cfg, tmp_path / "one", progress=False, log=lambda _: None).run()
    r = torchrun_train("dgtr", tmp_path / "c.toml", tmp_path / "two")
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.count("wrote ") == 1  # rank 0 alone reports (and writes)
    # the same losses step by step (global-batch means on rank 0's log), within float noise
    rows = [list(csv.DictReader((tmp_path / run / "losses.csv").open())) for run in ("one", "two")]
    assert len(rows[0]) == len(rows[1]) >= 3  # epoch ends and stage boundaries
    for a, b in zip(*rows):
        assert a["stage"] == b["stage"]
        for k in (k for k in a if k.startswith("loss")):
            assert (a[k] == "") == (b[k] == ""), (a["step"], k)
            if a[k]:
                assert float(b[k]) == pytest.approx(float(a[k]), rel=1e-3, abs=1e-7), (a["step"], k)
    # and the same weights, up to Adam's lr-sized steps on parameters whose gradient is float noise
    _, one = load_checkpoint(tmp_path / "one" / "model", method="dgtr")
    _, two = load_checkpoint(tmp_path / "two" / "model", method="dgtr")
    assert one.keys() == two.keys()
    # (the chamfer term, summed as over 1,024 points, gives several parameters float-noise
    # gradients that Adam turns into lr-sized steps: most entries agree, none moves further)
    floats = [k for k in one if one[k].is_floating_point()]
    close = [float(((one[k] - two[k]).abs() < 1e-5).float().mean()) for k in floats]
    assert sum(close) / len(close) > 0.85, [(k, c) for k, c in zip(floats, close) if c < 1]
    bound = 10 * cfg.train.lr * cfg.train.total_steps
    assert max(float((one[k] - two[k]).abs().max()) for k in floats) < bound


@pytest.fixture(scope="module")
def tiny_model(fx, tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    Trainer(tiny(fx, "train.dmt_steps=1", "train.smw_steps=0", "train.smpt_steps=0"), out, progress=False,
            log=lambda _: None).run()
    return out / "model"


def test_bad_clouds_are_reported_per_observation(tiny_model, capsys):
    """A cloud with NaNs, or with fewer points than the first set-abstraction layer
    needs, gets no grasps and one stderr line; the other observations are predicted."""
    from dgtr.learning.method import Observation
    from dgtr.model.method import DGTRMethod

    m = DGTRMethod(checkpoint=tiny_model, tta=False)
    g = torch.Generator().manual_seed(0)
    good = (torch.rand(128, 3, generator=g) - 0.5) * 0.1
    nan = good.clone()
    nan[5, 1] = float("nan")
    obs = [Observation(code=c, scale=1.0, points=p, normals=torch.zeros_like(p))
           for c, p in (("ok", good), ("nan", nan), ("short", good[:20]), ("ok2", good.flip(0)))]
    out = m.predict(obs, seed=0)
    assert [len(o) for o in out] == [4, 0, 0, 4]
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and "nan" in err[0] and "non-finite" in err[0] and "short" in err[1] and "(20, 3)" in err[1]


def test_checkpoint_of_another_architecture_is_refused(tiny_model, tmp_path):
    import shutil

    from dgtr.learning.method import MethodError
    from dgtr.model.method import DGTRMethod

    other = tmp_path / "other"
    shutil.copytree(tiny_model, other)
    doc = json.loads((other / "config.json").read_text())
    doc["config"]["model"]["d_model"] = 64  # the weights are d_model 32
    (other / "config.json").write_text(json.dumps(doc))
    with pytest.raises(MethodError, match="do not fit"):
        DGTRMethod(checkpoint=other)
    (other / "weights.pt").write_bytes(b"\x00" * 64)  # corrupt
    from dgtr.errors import DataError

    with pytest.raises(DataError, match="weights.pt"):  # exit 1, naming the file
        DGTRMethod(checkpoint=other)


def test_ship_stores_float16_weights_that_load_into_the_model(tiny_model, tmp_path):
    from bench.cli import main
    from dgtr.model.method import load_dgtr

    dest = tmp_path / "shipped"
    assert main(["ship", "dgtr", str(tiny_model.parent), "--out", str(dest)]) == 0
    meta = json.loads((dest / "config.json").read_text())["meta"]
    assert meta["stored_dtype"] == "float16" and 0 < meta["max_rounding_error"] < 1e-2
    assert (dest / "config.toml").is_file() and (dest / "losses.csv").is_file()
    state = torch.load(dest / "weights.pt", weights_only=True)
    assert all(v.dtype == torch.float16 for v in state.values() if v.is_floating_point())
    (full, _), (half, _) = load_dgtr(tiny_model), load_dgtr(dest)
    assert all(p.dtype == torch.float32 for p in half.parameters())
    pts = torch.rand(2, 128, 3) * 0.1
    with torch.no_grad():
        a, b = full(pts), half(pts)
    assert torch.allclose(a["translation"], b["translation"], atol=1e-3)
    assert not torch.equal(a["translation"], b["translation"])  # really the rounded weights


def test_dgtr_star_reuses_the_tta_of_the_same_batch(tiny_model):
    """Two labels on one batch (``dgtr`` then ``dgtr_star``) refine it once; the result
    equals a fresh computation (AB-TTA is deterministic)."""
    import dgtr.model.method as method
    from dgtr.learning.method import Observation

    g = torch.Generator().manual_seed(1)
    pts = (torch.rand(128, 3, generator=g) - 0.5) * 0.1
    obs = [Observation(code="a", scale=1.0, points=pts, normals=torch.zeros_like(pts))]
    full = method.DGTRMethod(checkpoint=tiny_model, tta_steps=3)
    star = method.DGTRMethod(checkpoint=tiny_model, tta_steps=3, top_k=2)
    method._TTA_CACHE.clear()
    a = full.predict(obs, seed=0)[0]
    key = next(iter(method._TTA_CACHE))
    b = star.predict(obs, seed=0)[0]
    assert next(iter(method._TTA_CACHE)) == key and len(b) == 2  # reused, then the top 2 kept
    method._TTA_CACHE.clear()
    c = star.predict(obs, seed=0)[0]  # recomputed
    assert torch.equal(b.joints, c.joints) and torch.equal(b.rotation, c.rotation)
    other = method.DGTRMethod(checkpoint=tiny_model, tta_steps=4).predict(obs, seed=0)[0]
    assert not torch.equal(other.joints, a.joints)  # another TTA setting is not served from the cache


def test_max_objects_subsets_after_the_validation_split(tmp_path):
    """train.max_objects: an evenly spaced subset of the training objects, after the
    validation split (a training-set-size curve)."""
    cfg = TrainConfig.default().override(TINY_MODEL + ['train.dataset="mini:train"', "train.max_objects=20",
                                                       "train.val_objects=4", "train.n_points=128"])
    tr = Trainer(cfg, tmp_path / "run", progress=False, log=lambda s: None)
    assert len(tr.split["train"]) == 20 and len(tr.split["val"]) == 4
    full = Trainer(cfg.override(["train.max_objects=0"]), tmp_path / "all", progress=False, log=lambda s: None)
    assert full.split["val"] == tr.split["val"] and len(full.split["train"]) == 56  # the same validation objects
    assert set(tr.split["train"]) <= set(full.split["train"])
    assert len({c.split("-")[1] for c in tr.split["train"]}) == 12  # every kind is kept
    with pytest.raises(UsageError, match="max_objects"):
        Trainer(cfg.override(["train.max_objects=-1"]), tmp_path / "bad", progress=False, log=lambda s: None)


def test_drop_last_keeps_every_batch_full(fx, tmp_path):
    tr = Trainer(tiny(fx, "train.batch_size=3", "train.drop_last=true"), tmp_path / "run", progress=False,
                 log=lambda s: None)
    n = len(tr.train_items)
    assert n % 3 and tr.steps_per_epoch() == n // 3
    assert all(len(tr.batch_of(s)) == 3 for s in range(3 * tr.steps_per_epoch()))
    short = Trainer(tiny(fx, "train.batch_size=3"), tmp_path / "short", progress=False, log=lambda s: None)
    assert len(short.batch_of(short.steps_per_epoch() - 1)) == n % 3  # the default keeps a short last batch


def test_the_matching_is_recorded_under_the_training_steps_statistics(fx, tmp_path):
    """Train-mode BatchNorm on full batches, dropout off, running statistics untouched: the
    recorded assignment is the matcher's on exactly that forward pass (eval mode, with
    running statistics far from the batch's, would give another)."""
    cfg = tiny(fx, "model.pos_norm=\"batch\"", "train.drop_last=true")
    tr = Trainer(cfg, tmp_path / "run", progress=False, log=lambda s: None)
    tr.train_step()
    with torch.no_grad():
        for name, buf in tr.model.named_buffers():
            if name.endswith("running_mean"):
                buf.add_(10.0)  # eval mode would now see nonsense
    before = {k: v.clone() for k, v in tr.model.named_buffers()}
    tr.recipe.record_matching(tr)
    assert all(torch.equal(before[k], v) for k, v in tr.model.named_buffers())
    assert tr.model.training
    items = tr.train_items[:cfg.train.batch_size]
    tr.model.train()
    for m in tr.model.modules():
        if isinstance(m, (torch.nn.Dropout, torch.nn.MultiheadAttention)):
            m.eval()
    with torch.no_grad():
        outputs, targets = tr.recipe.forward(tr, items, step=None)
        final = {k: v for k, v in outputs.items() if k != "aux_outputs"}
        want = tr.criteria["dmt"].matcher(final, targets)
    for i, (p, q) in zip(items, want):
        assert torch.equal(tr.matching[i][0], p.cpu()) and torch.equal(tr.matching[i][1], q.cpu())


def test_cached_grouping_gives_the_uncached_forward(fx, tmp_path):
    tr = Trainer(tiny(fx), tmp_path / "run", progress=False, log=lambda s: None)
    tr.model.eval()
    items = tr.train_items[:2]
    with torch.no_grad():
        cached, targets = tr.recipe.forward(tr, items, step=None)
        plain = tr.model(torch.stack([t["points"] for t in targets]))
    assert set(tr.grouping) == set(items)
    assert torch.equal(cached["translation"], plain["translation"])
    assert torch.equal(cached["joints"], plain["joints"])


def test_a_run_resumes_with_more_threads_but_not_with_other_maths(fx, tmp_path):
    cfg = tiny(fx, "train.dmt_steps=2", "train.smw_steps=0", "train.smpt_steps=0", "train.threads=1")
    Trainer(cfg, tmp_path / "run", progress=False, log=lambda s: None).run()
    again = Trainer(cfg.override(["train.threads=2"]), tmp_path / "run", progress=False, log=lambda s: None)
    assert again.resume_if_possible() and again.step == 2
    with pytest.raises(UsageError, match="another configuration"):
        Trainer(cfg.override(["train.lr=0.1"]), tmp_path / "run", progress=False, log=lambda s: None).run()
