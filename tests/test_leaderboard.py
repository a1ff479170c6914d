"""[harness]: t_inf_ms and summary.md in a run; `bench leaderboard` merges and refuses;
`bench check` passes against itself and fails on a regressed copy (and on an improved
one unless allowed: tests/test_gate.py has the rest of the gate)."""
import csv
import json
import shutil

import pandas as pd
import pytest

from bench.cli import main
from bench.gate import check, read_bands
from bench.leaderboard import LEADERBOARD_COLUMNS, leaderboard
from bench.summary import HIGHER_IS_BETTER, METRICS, SUMMARY_COLUMNS
from conftest import gt_run

TOL = {m: 0.5 for m in METRICS}


@pytest.fixture(scope="module")
def fixture_root(fixture3):
    return fixture3


def _run(root, out, *extra):
    return gt_run(root, out, *extra, methods="gt,twice=gt")


@pytest.fixture(scope="module")
def run_a(tmp_path_factory, fixture_root):
    return _run(fixture_root, tmp_path_factory.mktemp("a"))


def test_summary_has_t_inf_and_markdown(run_a):
    rows = list(csv.DictReader((run_a / "summary.csv").open()))
    assert list(rows[0]) == SUMMARY_COLUMNS and SUMMARY_COLUMNS[-1] == "t_inf_ms"
    assert all(float(r["t_inf_ms"]) > 0 for r in rows)
    objects = list(csv.DictReader((run_a / "objects.csv").open()))
    assert all(float(o["t_inf_ms"]) > 0 for o in objects)  # 2 objects <= the default 10 timed
    md = (run_a / "summary.md").read_text()
    assert "| method |" in md and "T_inf (ms)" in md and "η_success" in md and md.count("\n| gt |") == 1
    manifest = json.loads((run_a / "manifest.json").read_text())
    assert manifest["hardware"]["cpu_count"] >= 1 and "torch_threads" in manifest["hardware"]


def test_timing_objects_zero_leaves_t_inf_blank(tmp_path, fixture_root):
    out = _run(fixture_root, tmp_path / "z", "--timing-objects", "0")
    rows = list(csv.DictReader((out / "summary.csv").open()))
    assert all(r["t_inf_ms"] in ("", "nan") for r in rows)


def test_leaderboard_merges_ranks_and_exports(run_a, tmp_path):
    b = tmp_path / "b"
    shutil.copytree(run_a, b)
    board = leaderboard([run_a, b])
    assert list(board.columns) == LEADERBOARD_COLUMNS and len(board) == 4
    assert list(board["rank"]) == [1, 2, 3, 4]
    assert (board["success_any"].diff().dropna() <= 0).all()
    assert set(board["run"]) == {str(run_a), str(b)} and (board["protocol"] == "dexgraspnet").all()
    out = tmp_path / "lb.csv"
    assert main(["leaderboard", str(run_a), str(b), "--export", str(out), "--md", str(tmp_path / "lb.md")]) == 0
    assert list(pd.read_csv(out).columns) == LEADERBOARD_COLUMNS
    assert "T_inf (ms)" in (tmp_path / "lb.md").read_text()


def test_leaderboard_refuses_mixed_runs_unless_told(run_a, tmp_path, fixture_root, capsys):
    other = _run(fixture_root, tmp_path / "other", "--set", "hold_time=0.25")  # another protocol
    assert main(["leaderboard", str(run_a), str(other), "--export", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert "not comparable" in err and "hold_time" in err and "--allow-mixed" in err
    assert not (tmp_path / "x.csv").exists()
    board = leaderboard([run_a, other], allow_mixed=True)
    assert len(board) == 4
    fewer = _run(fixture_root, tmp_path / "fewer", "--max-objects", "1")  # other objects
    with pytest.raises(Exception, match="objects scored"):
        leaderboard([run_a, fewer])


def test_leaderboard_refuses_an_unfinished_run(run_a, tmp_path, capsys):
    b = tmp_path / "b"
    shutil.copytree(run_a, b)
    (b / "summary.csv").unlink()
    assert main(["leaderboard", str(run_a), str(b), "--export", str(tmp_path / "x.csv")]) == 1
    assert "not finished" in capsys.readouterr().err


def test_check_passes_against_itself(run_a, capsys):
    assert check(run_a, run_a, TOL).ok
    assert main(["check", str(run_a), "--reference", str(run_a)]) == 0
    out = capsys.readouterr().out
    assert "no regression" in out and "t_inf_ms" in out  # the default file does not check wall time


def _copy_with(run, dst, metric, delta):
    shutil.copytree(run, dst)
    f = pd.read_csv(dst / "summary.csv")
    f[metric] = f[metric] + delta
    f.to_csv(dst / "summary.csv", index=False)
    return dst


@pytest.mark.parametrize("metric", METRICS)
def test_check_is_direction_aware(run_a, tmp_path, metric):
    worse = 1.0 if not HIGHER_IS_BETTER[metric] else -1.0
    bad = _copy_with(run_a, tmp_path / "bad", metric, worse)
    result = check(bad, run_a, TOL)
    assert not result.ok and len(result.failures) == 2 and all(metric in f for f in result.failures)
    good = _copy_with(run_a, tmp_path / "good", metric, -worse)  # better: an improvement to review
    result = check(good, run_a, TOL)
    assert not result.ok and not result.failures and len(result.improvements) == 2
    assert check(good, run_a, TOL, allow_improvement=True).ok
    within = _copy_with(run_a, tmp_path / "within", metric, 0.4 * worse)
    assert check(within, run_a, TOL).ok


def test_check_cli_prints_a_readable_diff(run_a, tmp_path, capsys):
    bad = _copy_with(run_a, tmp_path / "bad", "success_any", -30.0)  # the committed band: 1 grasp of 6 = 16.7
    assert main(["check", str(bad), "--reference", str(run_a)]) == 1
    out = capsys.readouterr().out
    assert "REGRESSION" in out and "gt: success_any" in out and "band ±16.7 (1 of 6 grasps)" in out


def test_check_fails_on_a_missing_method_or_another_benchmark(run_a, tmp_path, fixture_root):
    one = tmp_path / "one"
    shutil.copytree(run_a, one)
    f = pd.read_csv(one / "summary.csv")
    f[f["method"] == "gt"].to_csv(one / "summary.csv", index=False)
    assert any("twice: missing" in x for x in check(one, run_a, TOL).failures)
    other = _run(fixture_root, tmp_path / "other", "--set", "hold_time=0.25")
    assert any("protocol" in x for x in check(other, run_a, TOL).failures)


def test_tolerance_file_errors(tmp_path):
    p = tmp_path / "t.toml"
    p.write_text("[tolerances]\nsucess_any = 1\n")
    with pytest.raises(Exception, match="unknown metric"):
        read_bands(p)
    p.write_text("[tolerances]\nq1 = -1\n")
    with pytest.raises(Exception, match="non-negative"):
        read_bands(p)
    p.write_text("[bands]\nq1 = { flips = 1 }\n")
    with pytest.raises(Exception, match="abs band"):
        read_bands(p)
    p.write_text("[bands]\nsuccess_any = { flips = 1, abs = 2 }\n")
    with pytest.raises(Exception, match="exactly one"):
        read_bands(p)
    assert set(read_bands().bands) <= set(METRICS)  # the committed file


def test_dgtr_timing_is_uncached_and_changes_no_grasp(monkeypatch):
    """DGTR memoises AB-TTA for a repeated batch; inside uncached() it recomputes and
    leaves the cache as it was (so a scored batch's grasps never depend on the timing)."""
    import torch

    from bench.evaluate import observations
    from dgtr.data.specs import open_dataset
    from dgtr.model import method as dm

    ds = open_dataset("mini:test")
    code = ds.codes[0]
    obs = observations(code, ds.load_object(code), ds.grasps(code, dtype=torch.float64).scale.numpy())[:1]
    from dgtr.model import tta

    calls = []
    real = tta.ab_tta
    monkeypatch.setattr(tta, "ab_tta", lambda *a, **k: calls.append(1) or real(*a, **k))
    monkeypatch.setattr(dm, "_TTA_CACHE", {})  # an earlier test may have cached this very batch
    m = dm.DGTRMethod(tta_steps=2)
    first = m.predict(obs, seed=0)[0]
    m.predict(obs, seed=0)
    assert len(calls) == 1  # the second call was served from the cache
    key = next(iter(dm._TTA_CACHE))
    with m.uncached():
        again = m.predict(obs, seed=0)[0]
        assert list(dm._TTA_CACHE) == [key]
    assert len(calls) == 2  # recomputed
    assert torch.equal(first.translation, again.translation)  # deterministic
    assert m._use_cache
