"""Synthesis driver: resumable and deterministic; bad objects reported, not fatal; the
dataset it writes reads back (DexGraspNet layout, splits, torch Dataset)."""
import json

import numpy as np
import pytest
import torch
import trimesh

from dgtr.synthesis.build import build_dataset, write_dataset
from dgtr.data.dexgraspnet import DatasetError, DexGraspNetDataset
from dgtr.data.torch_dataset import GraspSetDataset, collate_grasp_sets
from dgtr.objects.mesh import MeshError
from dgtr.objects.sources import convex_pieces, load_source, source_kind
from dgtr.synthesis import pipeline
from dgtr.synthesis.optimizer import SynthesisConfig
from dgtr.synthesis.pipeline import BuildSettings, ObjectJob, SettingsMismatch, load_outcome, run_jobs

TINY = BuildSettings(synthesis=SynthesisConfig(n_steps=8, n_object_points=64), hands_per_round=3, max_rounds=1,
                     target=1)
JOBS = [ObjectJob("proc-box-000", "procedural:box:0", 0.1), ObjectJob("proc-sphere-000", "procedural:sphere:0", 0.08)]


def _arrays(work, code):
    o = load_outcome(work / f"{code}.npz")
    return {k: v for k, v in o.items() if not k.startswith("seconds")}


def test_resume_after_interruption_equals_uninterrupted(tmp_path, monkeypatch):
    clean = tmp_path / "clean"
    assert run_jobs(JOBS, clean, TINY, progress=False) == {j.code: None for j in JOBS}

    # a run killed while synthesising the second object: the first is saved, the second
    # left nothing but a stale temporary file
    real = pipeline.synthesize_object

    def dies_on_sphere(job, settings, **kw):
        if job.code == "proc-sphere-000":
            (resumed / "proc-sphere-000.npz.tmp.npz").write_bytes(b"half written")
            raise KeyboardInterrupt
        return real(job, settings, **kw)

    resumed = tmp_path / "resumed"
    monkeypatch.setattr(pipeline, "synthesize_object", dies_on_sphere)
    with pytest.raises(KeyboardInterrupt):
        run_jobs(JOBS, resumed, TINY, progress=False)
    assert (resumed / "proc-box-000.npz").is_file() and not (resumed / "proc-sphere-000.npz").exists()
    monkeypatch.setattr(pipeline, "synthesize_object", real)
    mtime = (resumed / "proc-box-000.npz").stat().st_mtime_ns
    run_jobs(JOBS, resumed, TINY, progress=False)
    assert (resumed / "proc-box-000.npz").stat().st_mtime_ns == mtime  # done objects are not redone
    for job in JOBS:
        a, b = _arrays(clean, job.code), _arrays(resumed, job.code)
        assert a.keys() == b.keys()
        for k in a:
            assert np.array_equal(a[k], b[k]), k
    o = load_outcome(clean / "proc-box-000.npz")
    assert o["translation"].shape == (3, 3) and o["held"].shape == (3, 6) and o["curve"].shape == (1, 9)
    assert set(pipeline.ENERGY_TERMS) <= set(o)


def test_other_settings_refuse_the_work_folder(tmp_path):
    run_jobs(JOBS[:1], tmp_path, TINY, progress=False)
    other = BuildSettings(synthesis=SynthesisConfig(n_steps=9, n_object_points=64), hands_per_round=3,
                          max_rounds=1, target=1)
    with pytest.raises(SettingsMismatch, match="other synthesis settings"):
        run_jobs(JOBS[:1], tmp_path, other, progress=False)
    with pytest.raises(ValueError, match="duplicate object codes"):
        run_jobs(JOBS[:1] * 2, tmp_path / "dup", TINY, progress=False)


def test_bad_objects_are_reported_and_skipped(tmp_path):
    flat = tmp_path / "flat.obj"
    trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]]).export(flat)
    missing = tmp_path / "missing.obj"
    jobs = JOBS[:1] + [ObjectJob("flat", f"file:{flat}", 0.1), ObjectJob("missing", f"file:{missing}", 0.1)]
    out = tmp_path / "ds"
    manifest = build_dataset(jobs, out, work=tmp_path / "work", settings=TINY, progress=False, command=["test"])
    skipped = {s["code"]: s["reason"] for s in manifest["skipped"]}
    assert "flat.obj" in skipped["flat"] and "missing.obj: no such mesh file" in skipped["missing"]
    # the unusable mesh is remembered; the missing file is retried once it appears
    assert (tmp_path / "work" / "flat.error.txt").is_file() and not (tmp_path / "work" / "missing.error.txt").exists()
    # eight optimiser steps leave the hands off the box (deterministic for this seed):
    # nothing validates, which is reported with a reason and writes no files
    assert manifest["objects"] == []
    assert skipped["proc-box-000"] == "no synthesised grasp held in all six directions"
    assert not (out / "dataset").exists()
    assert (out / "synthesis.csv.gz").is_file() and json.loads((out / "manifest.json").read_text())["command"] == ["test"]


def test_unusable_meshes_raise_clear_errors(tmp_path):
    with pytest.raises(ValueError, match=r"procedural:<kind>:<integer seed>"):
        load_source("procedural:box")
    with pytest.raises(FileNotFoundError, match="no such mesh file"):
        load_source(str(tmp_path / "nope.obj"))
    sliver = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(MeshError, match="myobj"):
        convex_pieces(sliver, name="myobj")
    assert source_kind("procedural:mug:3") == "mug" and source_kind("file:/x/y.obj") == "file"


def test_convex_meshes_skip_coacd_and_hulls_are_capped():
    box = load_source("procedural:box:0")
    assert len(convex_pieces(box, name="box")) == 1
    ball = trimesh.creation.icosphere(subdivisions=4)  # 2,562 vertices
    (piece,) = convex_pieces(ball, name="ball", max_hull_vertices=64)
    assert len(piece.vertices) == 64 and piece.volume > 0.9 * ball.volume
    assert len(convex_pieces(ball, name="ball", max_hull_vertices=None)[0].vertices) == 2562


def _fake_outcome(work, job, n, valid):
    """A work-folder entry as synthesize_object writes it (poses from the fixture hands)."""
    from dgtr.synthesis.optimizer import initialize_grasps

    piece = load_source(job.source)
    from dgtr.objects.model import ObjectModel

    obj = ObjectModel([piece], dtype=torch.float64)
    g = initialize_grasps(obj, n, job.scale, config=SynthesisConfig(), generator=torch.Generator().manual_seed(0))
    held = np.zeros((n, 6), bool)
    held[valid] = True
    out = dict(translation=g.translation.numpy(), rotation=g.rotation.numpy(), joints=g.joints.numpy(),
               scale=g.scale.numpy(), held=held, success_all=held.all(1),
               reason=np.where(held.all(1), "", "slipped"), penetration_m=np.full(n, 1e-3),
               round=np.zeros(n, int), curve=np.zeros((1, 3)), seconds_synthesis=np.array(1.0),
               seconds_judge=np.array(1.0), n_pieces=np.array(1), piece_vertices_0=piece.vertices,
               piece_faces_0=piece.faces, **{k: np.arange(n, dtype=float) for k in pipeline.ENERGY_TERMS})
    np.savez(work / f"{job.code}.npz", **out)


def test_written_dataset_reads_back_with_splits_and_torch_dataset(tmp_path):
    work, out = tmp_path / "work", tmp_path / "ds"
    work.mkdir()
    jobs = [ObjectJob("a", "procedural:box:0", 0.1, "train"), ObjectJob("b", "procedural:sphere:0", 0.06, "test")]
    _fake_outcome(work, jobs[0], 5, [0, 2, 3])
    _fake_outcome(work, jobs[1], 4, [1])
    m = write_dataset(jobs, work, out, TINY, {"a": None, "b": None}, command=["x"])
    assert m["splits"] == {"train": ["a"], "test": ["b"]}
    assert [o["n_validated"] for o in m["objects"]] == [3, 1]
    assert m["objects"][0]["failure_reasons"] == {"slipped": 2}
    from dgtr.synthesis.build import yield_by_kind

    rows = {r["kind"]: r for r in yield_by_kind(m)}
    assert rows["box"]["synthesized"] == 5 and rows["box"]["validated"] == 3 and rows["box"]["yield_pct"] == 60.0
    assert rows["sphere"]["validated_per_cpu_s"] == 0.5  # 1 validated in 1 s synthesis + 1 s judge
    ds = DexGraspNetDataset(out, split="train")
    assert ds.codes == ["a"] and DexGraspNetDataset(out).codes == ["a", "b"]
    rec = ds.records("a")
    assert [r["energy"]["total"] for r in rec] == [0.0, 2.0, 3.0] and rec[0]["held"] == [True] * 6
    with pytest.raises(DatasetError, match="unknown split 'val'"):
        DexGraspNetDataset(out, split="val")

    tds = GraspSetDataset(DexGraspNetDataset(out), n_points=256, seed=3)
    assert len(tds) == 2
    item = tds[0]
    assert item["points"].shape == (256, 3) and item["joints"].shape == (3, 22) and item["scale"] == 0.1
    assert item["points"].norm(dim=1).max() <= 0.1 + 1e-6  # normalised radius 1/1.03, times scale
    again = GraspSetDataset(DexGraspNetDataset(out), n_points=256, seed=3)[0]
    assert torch.equal(item["points"], again["points"])
    other = GraspSetDataset(DexGraspNetDataset(out), n_points=256, seed=4)[0]
    assert not torch.equal(item["points"], other["points"])
    batch = collate_grasp_sets([tds[0], tds[1]])
    assert batch["translation"].shape == (2, 3, 3) and batch["grasp_mask"].sum(1).tolist() == [3, 1]
    assert torch.equal(batch["rotation"][1, 2], torch.eye(3))


def test_same_result_with_two_workers(tmp_path):
    run_jobs(JOBS, tmp_path / "one", TINY, progress=False)
    run_jobs(JOBS[::-1], tmp_path / "two", TINY, workers=2, progress=False)  # other order, other processes
    for job in JOBS:
        a, b = _arrays(tmp_path / "one", job.code), _arrays(tmp_path / "two", job.code)
        assert all(np.array_equal(a[k], b[k]) for k in a)


def test_changed_source_refuses_reuse_and_errors_are_retried(tmp_path, monkeypatch):
    mesh = tmp_path / "thing.obj"
    trimesh.creation.box(extents=[1.0, 0.5, 0.3]).export(mesh)
    job = ObjectJob("thing", f"file:{mesh}", 0.1)
    work = tmp_path / "work"
    real = pipeline.synthesize_object

    def flaky(job, settings, **kw):
        raise RuntimeError("transient")

    monkeypatch.setattr(pipeline, "synthesize_object", flaky)
    status = run_jobs([job], work, TINY, progress=False)
    assert "RuntimeError: transient" in status["thing"] and "retried next run" in status["thing"]
    monkeypatch.setattr(pipeline, "synthesize_object", real)
    assert run_jobs([job], work, TINY, progress=False) == {"thing": None}
    trimesh.creation.box(extents=[1.0, 0.5, 0.4]).export(mesh)  # the user edits the mesh
    with pytest.raises(SettingsMismatch, match="changed since"):
        run_jobs([job], work, TINY, progress=False)
    with pytest.raises(SettingsMismatch, match="at scale 0.1, the job asks for .* at 0.12"):
        run_jobs([ObjectJob("thing", f"file:{mesh}", 0.12)], work, TINY, progress=False)


def test_bench_synth_cli(tmp_path, capsys):
    from bench.cli import main

    out = tmp_path / "ds"
    # 3 optimiser steps validate nothing: a build that produced nothing exits 1 and says why
    assert main(["synth", "procedural:box:0", "--hands", "2", "--steps", "3", "--rounds", "1", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "nothing produced" in err and "2 grasps synthesised, none validated" in err
    assert (tmp_path / "ds-work" / "proc-box-0.npz").is_file()
    assert main(["synth", str(tmp_path / "nope.obj"), "--out", str(out)]) == 1
    assert "no such mesh file or folder" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["synth", "procedural:box:0", "--hands", "0", "--out", str(out)])
    assert e.value.code == 2 and "--hands: expected a positive integer" in capsys.readouterr().err
    assert main(["build-mini", "--max-objects", "3"]) == 2
    assert "would overwrite the bundled benchmark" in capsys.readouterr().err


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_synthesis_end_to_end_on_cuda():
    """The pipeline's CUDA path (synthesis on the GPU, the judge on the CPU) runs end to
    end: finite energies and poses, six judged directions per hand, grasps the CPU models
    read back."""
    from dgtr.grasp import GraspBatch
    from dgtr.hand.model import HandModel
    from dgtr.objects.model import ObjectModel
    from dgtr.synthesis.energy import HandPose, grasp_energy

    settings = BuildSettings(synthesis=SynthesisConfig(n_steps=40), hands_per_round=16, max_rounds=1, target=1)
    job = ObjectJob("mug", "procedural:mug:3", 0.1)
    out = pipeline.synthesize_object(job, settings)
    assert len(out["success_all"]) == 16 and np.isfinite(out["total"]).all()
    assert out["held"].shape == (16, 6)
    g = GraspBatch(*(torch.as_tensor(out[k]) for k in ("translation", "rotation", "joints", "scale"))).to(
        dtype=torch.float32)
    obj = ObjectModel(pipeline.outcome_pieces(out), dtype=torch.float32)
    hand = HandModel(dtype=torch.float32)
    assert torch.isfinite(HandPose.pack(g)).all() and hand.link_poses(g).shape[0] == 16
    terms = grasp_energy(hand, obj, g, torch.zeros(16, 4, dtype=torch.long), obj.surface_points(256)[0])
    assert torch.isfinite(terms["total"]).all()
