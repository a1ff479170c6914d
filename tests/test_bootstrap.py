"""[harness] Error bars (bench/bootstrap.py): a replicate is summarise() of the resampled
tables; intervals hold the point estimate, vanish on identical objects, follow the seed
and narrow with more objects; the leaderboard's paired marks; the default output is
unchanged; `bench run --bootstrap`, `bench bootstrap` and `bench leaderboard --bootstrap`."""
import filecmp
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.bootstrap import BOOTSTRAP_METRICS, add_intervals, object_values, replicates, resample_counts
from bench.cli import main
from bench.leaderboard import BOOTSTRAP_COLUMNS, LEADERBOARD_COLUMNS, leaderboard, write_leaderboard
from bench.summary import SUMMARY_COLUMNS, read_tables, run_title, summarise, summarise_run, write_summary, \
    write_summary_md
from conftest import gt_run

REFERENCE = Path(__file__).resolve().parents[1] / "results" / "reference" / "ci"
GRASP_COLS = ["method", "object", "q1", "pen_cm", "hand_depth_cm", "success_any", "success_all"]
OBJECT_COLS = ["method", "object", "n_grasps", "delta_t", "delta_r", "delta_q", "t_inf_ms"]


def _tables(outcomes: dict[str, list], *, seed: int = 0) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Synthetic ``(grasps, objects)``: ``outcomes[method][o]`` is object ``o``'s ``(G_o,)``
    0/1 success_any of the method's grasps (``G_o`` may be 0); the other columns are drawn
    from ``seed`` (Q1 > 0 mostly where held, some NaN Pen, a δt per object, 0 without grasps)."""
    rng = np.random.default_rng(seed)
    grasps, objects = [], []
    for m, per_object in outcomes.items():
        for j, held in enumerate(per_object):
            held = np.asarray(held, dtype=int)
            n = len(held)
            q1 = np.where(held > 0, rng.uniform(0.01, 0.3, n), np.where(rng.random(n) < 0.5, 0.0, 0.02))
            pen = np.where(rng.random(n) < 0.1, np.nan, rng.uniform(0.0, 0.8, n))
            depth = rng.uniform(0.0, 0.8, n)
            held_all = held * (rng.random(n) < 0.7)
            grasps += [dict(method=m, object=f"obj{j:03d}", q1=q1[b], pen_cm=pen[b], hand_depth_cm=depth[b],
                            success_any=held[b], success_all=held_all[b]) for b in range(n)]
            objects.append(dict(method=m, object=f"obj{j:03d}", n_grasps=n, delta_t=rng.uniform(0, 100) if n else 0.0,
                                delta_r=rng.uniform(0, 100) if n else 0.0, delta_q=rng.uniform(0, 100) if n else 0.0,
                                t_inf_ms=np.nan))
    return pd.DataFrame(grasps, columns=GRASP_COLS), pd.DataFrame(objects, columns=OBJECT_COLS)


def _varied(n_objects: int, *, seed: int, methods=("a", "b", "c"), grasps=(0, 12)) -> dict[str, list]:
    """Each method's outcomes on objects of varied difficulty and grasp counts (some 0)."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(0.05, 0.95, n_objects)
    sizes = rng.integers(*grasps, n_objects)
    return {m: [rng.random(int(s)) < p[o] for o, s in enumerate(sizes)] for m in methods}


def _rows_with_intervals(grasps, objects, *, n=400, seed=0):
    rows = summarise(grasps, objects, protocol="p")
    return add_intervals(rows, grasps, objects, n=n, seed=seed)


def test_a_replicate_is_summarise_of_the_resampled_tables():
    """The vectorised product against the slow, obvious reference: copy each drawn object's
    rows as many times as it was drawn and summarise those tables (delta_t included)."""
    outcomes = _varied(7, seed=1, grasps=(1, 12))  # 3 methods on 7 objects
    outcomes["a"][2] = []  # a has no grasps on obj002
    grasps, objects = _tables(outcomes, seed=1)
    methods = ["a", "b", "c"]
    ov = object_values(grasps, objects, methods)
    counts = resample_counts(len(ov.codes), 25, seed=3)  # (25, 7)
    counts[0] = 1  # the run itself
    counts[1] = 0
    counts[1, 2] = 7  # only obj002: no grasp-pooled value for a (NaN, as summarise gives), delta_t 0
    fast = replicates(ov, counts)  # (25, 3, 6)
    assert fast.shape == (25, 3, len(BOOTSTRAP_METRICS))
    for b, row in enumerate(counts):
        drawn = [code for code, c in zip(ov.codes, row) for _ in range(c)]
        g = pd.concat([grasps[grasps["object"] == code] for code in drawn])
        o = pd.concat([objects[objects["object"] == code] for code in drawn])
        slow = summarise(g, o, protocol="p", methods=methods)
        want = np.array([[r[k] for k in BOOTSTRAP_METRICS] for r in slow])  # (3, 6)
        np.testing.assert_allclose(fast[b], want, rtol=1e-12, atol=1e-12, equal_nan=True)
    dt = BOOTSTRAP_METRICS.index("delta_t")
    assert np.isnan(fast[1, 0, :dt]).all() and fast[1, 0, dt] == 0 and np.isfinite(fast[1, 1:]).all()


def test_intervals_contain_the_point_estimate():
    grasps, objects = _tables(_varied(25, seed=2), seed=2)
    rows = _rows_with_intervals(grasps, objects)
    for r in rows:
        for m in BOOTSTRAP_METRICS:
            assert r[f"{m}_lo"] <= r[m] <= r[f"{m}_hi"], (r["method"], m)
            assert r[f"{m}_hi"] - r[f"{m}_lo"] > 0, (r["method"], m)  # varied objects: a real width


def test_identical_objects_give_zero_width_intervals():
    grasps, objects = _tables({"a": [[1, 0, 1, 1, 0]], "b": [[0, 0, 1]]}, seed=4)
    copies = [(grasps.assign(object=f"obj{j:03d}"), objects.assign(object=f"obj{j:03d}")) for j in range(12)]
    grasps, objects = pd.concat([g for g, _ in copies]), pd.concat([o for _, o in copies])
    rows = _rows_with_intervals(grasps, objects)
    for r in rows:
        for m in BOOTSTRAP_METRICS:
            assert r[f"{m}_lo"] == pytest.approx(r[m], abs=1e-12) and r[f"{m}_hi"] == pytest.approx(r[m], abs=1e-12)


def test_the_seed_fixes_the_result():
    grasps, objects = _tables(_varied(15, seed=5), seed=5)
    one, again = _rows_with_intervals(grasps, objects, seed=7), _rows_with_intervals(grasps, objects, seed=7)
    other = _rows_with_intervals(grasps, objects, seed=8)
    assert one == again
    assert one != other
    np.testing.assert_array_equal(resample_counts(15, 50, 7), resample_counts(15, 50, 7))


def test_more_objects_give_narrower_intervals():
    def widths(n_objects):
        grasps, objects = _tables(_varied(n_objects, seed=6, grasps=(8, 9)), seed=6)
        r = _rows_with_intervals(grasps, objects, n=500)[0]
        return np.array([r[f"{m}_hi"] - r[f"{m}_lo"] for m in BOOTSTRAP_METRICS])

    few, many = widths(10), widths(160)
    assert (many < 0.6 * few).all(), (few, many)  # about 1/sqrt(16) = 0.25 in theory


def _fake_run(out: Path, grasps: pd.DataFrame, objects: pd.DataFrame, *, seed: int = 0) -> Path:
    """A finished run folder from synthetic tables (what the leaderboard and bootstrap read)."""
    out.mkdir(parents=True)
    grasps.to_csv(out / "grasps.csv", index=False)
    objects.to_csv(out / "objects.csv", index=False)
    methods = list(dict.fromkeys(objects["method"]))
    codes = sorted(set(objects["object"]))
    manifest = dict(dataset="synthetic", split="test", dataset_digest="d" * 8, objects=codes,
                    methods=[dict(label=m) for m in methods], protocol=dict(name="p"), grasps_per_object=None,
                    seed=seed, git_commit="abc", finished="now")
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    write_summary(out / "summary.csv", summarise(grasps, objects, protocol="p", methods=methods))
    return out


def _marks(board, metric="success_any"):
    return dict(zip(board["method"], board[f"{metric}_vs_best"]))


def test_the_leaderboard_marks_a_gap_inside_the_intervals_and_not_one_far_outside(tmp_path):
    rng = np.random.default_rng(9)
    p = rng.uniform(0.2, 0.95, 30)  # (30,) object difficulty
    draw = lambda: [rng.random(10) < p[o] for o in range(30)]  # noqa: E731 -- one method's outcomes
    grasps, objects = _tables({"a": draw(), "b": draw(), "never": [np.zeros(10)] * 30}, seed=9)
    run = _fake_run(tmp_path / "run", grasps, objects)
    board = leaderboard([run], bootstrap=1000, seed=0)
    assert list(board.columns) == LEADERBOARD_COLUMNS + BOOTSTRAP_COLUMNS
    marks = _marks(board)
    assert sorted([marks["a"], marks["b"]]) == ["best", "inside"]  # the same method twice: a noise gap
    assert marks["never"] == "outside"
    worst = board[board["method"] == "never"].iloc[0]
    assert worst["success_any_diff_hi"] < -30
    write_leaderboard(board, tmp_path / "lb.csv", tmp_path / "lb.md")
    md = (tmp_path / "lb.md").read_text()
    assert md.count(" ≈ |") >= 1 and "**" in md and "paired bootstrap" in md
    assert list(pd.read_csv(tmp_path / "lb.csv").columns) == LEADERBOARD_COLUMNS + BOOTSTRAP_COLUMNS


def test_the_marks_are_paired_not_an_overlap_of_intervals(tmp_path):
    """b is a minus one held grasp on every object: its interval overlaps a's widely (the
    objects' difficulty dominates), but on the same resampled objects b is always 5 points
    lower, which the paired bootstrap sees."""
    rng = np.random.default_rng(10)
    p = rng.uniform(0.2, 0.9, 25)
    a = [np.r_[1, rng.random(19) < p[o]].astype(int) for o in range(25)]  # (20,) each, >= 1 held
    b = [np.r_[0, x[1:]] for x in a]
    grasps, objects = _tables({"a": a, "b": b}, seed=10)
    board = leaderboard([_fake_run(tmp_path / "run", grasps, objects)], bootstrap=500, seed=1)
    ra, rb = (board[board["method"] == m].iloc[0] for m in ("a", "b"))
    assert rb["success_any_hi"] > ra["success_any_lo"]  # the two intervals overlap
    assert rb["success_any_diff_lo"] == pytest.approx(-5) and rb["success_any_diff_hi"] == pytest.approx(-5)
    assert _marks(board)["b"] == "outside"


def test_leaderboard_bootstrap_pairs_runs_and_refuses_other_objects(tmp_path):
    grasps, objects = _tables(_varied(9, seed=11, methods=("a", "b")), seed=11)
    one = _fake_run(tmp_path / "one", grasps[grasps["method"] == "a"], objects[objects["method"] == "a"])
    two = _fake_run(tmp_path / "two", grasps[grasps["method"] == "b"], objects[objects["method"] == "b"])
    both = _fake_run(tmp_path / "both", grasps, objects)
    split = leaderboard([one, two], bootstrap=300, seed=2)
    joint = leaderboard([both], bootstrap=300, seed=2)  # the same rows in one run: the same draw
    cols = list(BOOTSTRAP_COLUMNS)
    pd.testing.assert_frame_equal(split.set_index("method")[cols], joint.set_index("method")[cols])
    fewer = objects[objects["object"] != "obj000"]
    other = _fake_run(tmp_path / "other", grasps[grasps["object"] != "obj000"], fewer)
    with pytest.raises(Exception, match="different objects"):
        leaderboard([one, other], allow_mixed=True, bootstrap=100)
    assert len(leaderboard([one, other], allow_mixed=True)) == 3  # without error bars: as before


def test_without_bootstrap_the_outputs_are_unchanged(tmp_path):
    """The committed CI reference's summary.csv and summary.md, remade from its tables, are
    the same bytes; with intervals, its first columns are still those bytes."""
    manifest = json.loads((REFERENCE / "manifest.json").read_text())
    protocol, labels = manifest["protocol"]["name"], [m["label"] for m in manifest["methods"]]
    rows = summarise_run(REFERENCE, protocol=protocol, methods=labels)
    write_summary(tmp_path / "summary.csv", rows)
    write_summary_md(tmp_path / "summary.md", rows,
                     title=run_title(manifest["dataset"], protocol, len(manifest["objects"])))
    assert filecmp.cmp(tmp_path / "summary.csv", REFERENCE / "summary.csv", shallow=False)
    assert filecmp.cmp(tmp_path / "summary.md", REFERENCE / "summary.md", shallow=False)
    lb = leaderboard([REFERENCE])
    assert list(lb.columns) == LEADERBOARD_COLUMNS
    with_bars = add_intervals(rows, *read_tables(REFERENCE), n=100, seed=0)
    write_summary(tmp_path / "bars.csv", with_bars)
    bars = pd.read_csv(tmp_path / "bars.csv", dtype=str, keep_default_na=False)
    plain = pd.read_csv(REFERENCE / "summary.csv", dtype=str, keep_default_na=False)
    pd.testing.assert_frame_equal(bars[SUMMARY_COLUMNS], plain)
    assert {f"{m}_lo" for m in BOOTSTRAP_METRICS} <= set(bars.columns)


def test_bench_bootstrap_adds_intervals_to_a_finished_run(tmp_path, capsys):
    run = tmp_path / "ci"
    shutil.copytree(REFERENCE, run, ignore=shutil.ignore_patterns("predictions"))
    with pytest.raises(SystemExit):  # the help texts format (a bare % in one breaks bench --help)
        main(["--help"])
    with pytest.raises(SystemExit):
        main(["bootstrap", "--help"])
    assert "bootstrap" in capsys.readouterr().out
    assert main(["bootstrap", str(run), "--n", "200"]) == 0
    assert "success_any" in capsys.readouterr().out
    plain = pd.read_csv(REFERENCE / "summary.csv", dtype=str, keep_default_na=False)
    bars = pd.read_csv(run / "summary.csv", dtype=str, keep_default_na=False)
    pd.testing.assert_frame_equal(bars[SUMMARY_COLUMNS], plain)
    md = (run / "summary.md").read_text()
    assert md.startswith((REFERENCE / "summary.md").read_text().splitlines()[0]) and "200 replicates, seed 0" in md
    assert "| gt | 3 | 141 | 0.153 [" in md
    assert json.loads((run / "manifest.json").read_text())["bootstrap"]["n"] == 200
    for name in ("grasps.csv", "objects.csv", "journal.jsonl"):
        assert filecmp.cmp(run / name, REFERENCE / name, shallow=False)
    assert main(["check", str(run), "--reference", str(REFERENCE)]) == 0  # the gate reads it as before
    board = leaderboard([run], bootstrap=200, seed=0).set_index("method")  # the same draw: the same intervals
    for m in BOOTSTRAP_METRICS:
        for end in ("lo", "hi"):
            got = board.loc[list(bars["method"]), f"{m}_{end}"].to_numpy()
            np.testing.assert_allclose(got, bars[f"{m}_{end}"].astype(float).to_numpy(), atol=1e-4)


def test_bench_run_bootstrap_end_to_end(tmp_path, fixture3, capsys):
    out = gt_run(fixture3, tmp_path / "run", "--bootstrap", "50", "--timing-objects", "0",
                 methods="gt,twice=gt")
    summary = pd.read_csv(out / "summary.csv", dtype=str, keep_default_na=False)
    assert list(summary.columns)[:len(SUMMARY_COLUMNS)] == SUMMARY_COLUMNS
    assert {f"{m}_{e}" for m in BOOTSTRAP_METRICS for e in ("lo", "hi")} <= set(summary.columns)
    write_summary(tmp_path / "plain.csv", summarise_run(out, protocol="dexgraspnet", methods=["gt", "twice"]))
    pd.testing.assert_frame_equal(summary[SUMMARY_COLUMNS], pd.read_csv(tmp_path / "plain.csv", dtype=str,
                                                                          keep_default_na=False))
    assert summary.loc[0, list(summary.columns[len(SUMMARY_COLUMNS):])].tolist() == \
        summary.loc[1, list(summary.columns[len(SUMMARY_COLUMNS):])].tolist()  # twice=gt: one draw for both
    assert json.loads((out / "manifest.json").read_text())["bootstrap"]["seed"] == 0
    assert "[" in (out / "summary.md").read_text()
    journal = (out / "journal.jsonl").read_bytes()
    capsys.readouterr()
    gt_run(fixture3, out, "--bootstrap", "60", "--timing-objects", "0", methods="gt,twice=gt")  # finished
    assert "adding bootstrap intervals" in capsys.readouterr().err
    assert (out / "journal.jsonl").read_bytes() == journal  # nothing simulated again
    assert "60 replicates" in (out / "summary.md").read_text()
