"""`bench run` is crash-safe: SIGKILL at random moments, rerun, same tables; Ctrl-C is clean;
`--out` reuse is checked (bench.journal)."""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bench.cli import main
from bench.journal import RunFolder
from dgtr.data.fixture import make_fixture
from dgtr.errors import DataError, UsageError

ROOT = Path(__file__).resolve().parents[1]
HOLD = "hold_time=0.2"


@pytest.fixture(scope="module")
def fx(tmp_path_factory):
    return make_fixture(tmp_path_factory.mktemp("fx"), grasps_per_object=3)


def _argv(fx, out, *extra):
    return ["run", "--dataset", f"dexgraspnet:{fx}", "--methods", "gt,gt2=gt", "--batch-objects", "2",
            "--workers", "1", "--out", str(out), "--set", HOLD, *extra]


def _spawn(fx, out) -> subprocess.Popen:
    # SIGINT back at its default, as under a terminal: a suite run in the background
    # (``cmd &`` in a script) starts with SIGINT ignored, and children inherit that
    return subprocess.Popen([sys.executable, "-m", "bench", *_argv(fx, out)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _tables(out: Path) -> dict[str, list[dict]]:
    out_ = {}
    for name in ("grasps.csv", "objects.csv", "summary.csv"):
        rows = list(csv.DictReader((out / name).open()))
        for r in rows:
            for wall in ("sim_seconds", "t_inf_ms"):  # wall times, the columns allowed to differ
                r.pop(wall, None)
        out_[name] = rows
    return out_


@pytest.fixture(scope="module")
def reference(fx, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    t0 = time.perf_counter()
    assert main(_argv(fx, out)) == 0
    return out, time.perf_counter() - t0


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _committed(out: Path) -> int:
    j = out / "journal.jsonl"
    return j.read_bytes().count(b"\n") if j.exists() else 0


def test_sigkill_at_random_points_resumes_to_the_same_tables(fx, reference, tmp_path):
    """Kill -9 at random moments -- during start-up, and a random time after the k-th
    object was committed (mid-object, mid-commit) for random increasing k -- then let the
    last attempt finish: the tables must equal an uninterrupted run's."""
    ref_out, _ = reference
    out = tmp_path / "run"
    rng = np.random.default_rng(20261216)
    units = 2 * 3
    targets = [0] + sorted(rng.choice(np.arange(1, units), size=3, replace=False).tolist())
    kills = 0
    for k in targets:
        p = _spawn(fx, out)
        deadline = time.time() + 120
        while p.poll() is None and _committed(out) < k and time.time() < deadline:
            time.sleep(0.02)
        time.sleep(float(rng.uniform(0.0, 3.0 if k == 0 else 0.6)))
        if p.poll() is None:
            os.kill(p.pid, signal.SIGKILL)
            kills += 1
        p.wait()
        time.sleep(0.2)
        try:  # nothing of the killed run may keep running (the orphan test checks workers exit)
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        if (out / "summary.csv").exists():  # only a complete run has one
            assert json.loads((out / "manifest.json").read_text()).get("finished")
    assert kills >= 3, f"only {kills} of {len(targets)} kills landed before the run finished"
    p = _spawn(fx, out)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert _tables(out) == _tables(ref_out)
    lines = (out / "journal.jsonl").read_text().splitlines()
    assert len(lines) == units == len({(json.loads(x)["method"], json.loads(x)["object"]) for x in lines})


def test_finished_run_is_not_redone_and_other_commands_are_refused(fx, reference, capsys):
    ref_out, _ = reference
    before = (ref_out / "grasps.csv").read_bytes()
    assert main(_argv(fx, ref_out)) == 0
    assert "already complete" in capsys.readouterr().err
    assert (ref_out / "grasps.csv").read_bytes() == before
    # another protocol, seed or method list on the same folder: exit 2, one line, nothing touched
    for extra in (["--set", "hold_time=0.3"], ["--seed", "1"]):
        assert main(_argv(fx, ref_out, *extra)) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "holds a run of another command" in err and "--force" in err
    assert (ref_out / "grasps.csv").read_bytes() == before


def test_force_starts_over(fx, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_argv(fx, out, "--max-objects", "1")) == 0
    assert main(_argv(fx, out)) == 2
    assert main(_argv(fx, out, "--force")) == 0
    assert len(list(csv.DictReader((out / "objects.csv").open()))) == 6


def test_ctrl_c_stops_cleanly_and_says_how_to_resume(fx, tmp_path):
    out = tmp_path / "run"
    p = _spawn(fx, out)
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "journal.jsonl").exists():
        time.sleep(0.2)
    assert p.poll() is None, p.communicate()
    os.killpg(p.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole group
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err and "rerun the same command to resume" in err
    assert not (out / "summary.csv").exists()
    assert main(_argv(fx, out)) == 0
    assert (out / "summary.csv").exists()


def test_out_folder_refusals(fx, tmp_path, capsys):
    f = tmp_path / "a-file"
    f.write_text("x")
    assert main(_argv(fx, f)) == 2
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert main(_argv(fx, foreign)) == 2
    assert main(_argv(fx, foreign, "--force")) == 2 and (foreign / "notes.txt").exists()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "manifest.json").write_text("{not json")
    assert main(_argv(fx, bad)) == 1
    errs = capsys.readouterr().err.splitlines()
    assert len(errs) == 4 and all(e.startswith("bench run: error: --out ") or "manifest.json: malformed" in e
                                  for e in errs)


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores file permissions")
def test_read_only_out(fx, tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert main(_argv(fx, ro)) == 1
        assert "not writable" in capsys.readouterr().err
    finally:
        ro.chmod(0o700)


def test_journal_cut_mid_line_is_dropped_and_edits_are_refused(tmp_path):
    out = tmp_path / "run"
    ident = dict(a=1)
    folder = RunFolder(out, ident).open()
    folder.write_manifest({})
    folder.commit("gt", "x", [{"q1": "0"}], {"q1": "0"})
    folder.commit("gt", "y", [], {"q1": ""})
    folder.close()
    j = out / "journal.jsonl"
    whole = j.read_bytes()
    j.write_bytes(whole[:-7])  # a kill in the middle of the second line
    again = RunFolder(out, ident).open()
    assert list(again.done) == [("gt", "x")] and j.read_bytes() == whole[:whole.index(b"\n") + 1]
    j.write_bytes(b"garbage\n" + whole)
    with pytest.raises(DataError, match="line 1 is not a journal entry"):
        RunFolder(out, ident).open()
    j.write_bytes(whole + whole)
    with pytest.raises(DataError, match="repeats gt/x"):
        RunFolder(out, ident).open()
    with pytest.raises(UsageError, match=r"differs in a\b"):
        RunFolder(out, dict(a=2)).open()


def test_force_also_clears_what_render_and_report_derived(tmp_path):
    """`bench render`'s pictures/ and `bench report`'s report.html, written into a run folder
    by default, describe that run: --force deletes them with it (anything else still blocks)."""
    out = tmp_path / "run"
    folder = RunFolder(out, dict(a=1)).open()
    folder.write_manifest({})
    folder.close()
    (out / "pictures").mkdir()
    (out / "pictures" / "dgtr_x.png").write_bytes(b"png")
    (out / "report.html").write_text("<html>")
    again = RunFolder(out, dict(a=2)).open(force=True)
    assert not (out / "pictures").exists() and not (out / "report.html").exists()
    again.write_manifest({})
    again.close()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(UsageError, match="also holds notes.txt"):
        RunFolder(out, dict(a=3)).open(force=True)


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc")
def test_unwritable_out_even_for_root(fx, capsys):
    for out, needle in (("/proc/self", "not writable"), ("/proc/no-such-dir/run", "/proc/no-such-dir")):
        assert main(_argv(fx, out)) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err
