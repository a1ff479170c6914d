"""The code version a resumable run is tied to ignores the results it writes."""
from __future__ import annotations

import subprocess

from dgtr.provenance import code_version, git_commit


def _git(cwd, *args):
    subprocess.run(["git", "-c", "user.email=t@t", "-c", "user.name=t", *args], cwd=cwd, check=True,
                   capture_output=True)


def test_results_do_not_change_the_code_version(tmp_path):
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "grasps.csv").write_text("a\n")
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "code.py").write_text("x = 1\n")
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", "-A")
    _git(tmp_path, "commit", "-qm", "c")
    clean = code_version(cwd=tmp_path / "pkg")
    assert "-dirty" not in clean
    # a run rewriting a tracked results file (e.g. bench experiment sota's folder): same code
    (tmp_path / "results" / "grasps.csv").write_text("b\n")
    assert code_version(cwd=tmp_path / "pkg") == clean and git_commit(cwd=tmp_path) == clean
    # a code change is still a different code version, and two different ones differ
    (tmp_path / "pkg" / "code.py").write_text("x = 2\n")
    one = code_version(cwd=tmp_path / "pkg")
    (tmp_path / "pkg" / "code.py").write_text("x = 3\n")
    two = code_version(cwd=tmp_path)
    assert one.startswith(clean + "-dirty-") and two.startswith(clean + "-dirty-") and one != two
