"""What a results file records about where it came from: git commit and package versions."""
from __future__ import annotations

import contextlib
import importlib.metadata as md
import platform
import subprocess
from pathlib import Path

__all__ = ["CODE_PATHS", "git_commit", "code_version", "package_versions", "hardware", "revision_worktree", "run_in_tree"]

_PACKAGES = ("torch", "mujoco", "numpy", "scipy", "trimesh", "pytorch_kinematics", "dgtr-bench")


#: what counts as the code: every tracked file but the results (a run writing into a
#: tracked results folder must not change its own code version, or it could never resume)
CODE_PATHS = (":(top)", ":(top,exclude)results")


def git_commit(*, cwd: Path | None = None) -> str:
    """HEAD's hash, with ``-dirty`` when tracked files outside ``results/`` have
    uncommitted changes; ``unknown`` outside a git checkout. ``cwd``: a folder of the
    checkout (default: this package's)."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], capture_output=True, text=True,
                              cwd=cwd or Path(__file__).parent, timeout=10).stdout.strip()

    try:
        head = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no", "--", *CODE_PATHS))
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head + ("-dirty" if dirty else "")) if head else "unknown"


def code_version(*, cwd: Path | None = None) -> str:
    """What a resumable run checks its code against: HEAD's hash, plus a digest of the
    uncommitted changes to tracked files outside ``results/`` when there are any
    (``<hash>-dirty-<sha256[:12]>``, so two different dirty trees differ); the installed
    dgtr-bench version outside git."""
    import hashlib

    commit = git_commit(cwd=cwd)
    if commit == "unknown":
        try:
            return "dgtr-bench " + md.version("dgtr-bench")
        except md.PackageNotFoundError:
            return "unknown"
    if not commit.endswith("-dirty"):
        return commit
    try:
        diff = subprocess.run(["git", "diff", "HEAD", "--binary", "--", *CODE_PATHS], capture_output=True,
                              cwd=cwd or Path(__file__).parent, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return commit
    return f"{commit}-{hashlib.sha256(diff).hexdigest()[:12]}"


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in _PACKAGES:
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "absent"
    return out


def hardware() -> dict:
    """Where a run ran: OS and architecture, the CPU's model name (Linux), logical cores,
    torch's intra-op threads, and the CUDA devices torch sees (names; empty without one)."""
    import os

    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    out = dict(platform=platform.platform(), machine=platform.machine(), cpu=cpu, cpu_count=os.cpu_count())
    try:
        import torch

        out["torch_threads"] = torch.get_num_threads()
        out["cuda"] = [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())] \
            if torch.cuda.is_available() else []
    except ImportError:
        pass
    return out


@contextlib.contextmanager
def revision_worktree(revision: str):
    """A temporary detached ``git worktree`` of this repository at ``revision``, removed
    on exit: yields its folder (for measurements that compare this tree with an older
    one side by side). A revision that cannot be checked out raises ``RuntimeError``."""
    import shutil
    import tempfile

    repo = Path(__file__).resolve().parents[1]
    tmp = Path(tempfile.mkdtemp(prefix="dgtr-baseline-"))
    try:
        subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", str(tmp / "tree"), revision],
                       check=True, capture_output=True, text=True)
    except (OSError, subprocess.CalledProcessError) as e:
        shutil.rmtree(tmp, ignore_errors=True)
        detail = getattr(e, "stderr", "") or str(e)
        raise RuntimeError(f"--baseline {revision}: cannot check it out in a git worktree of {repo} "
                           f"({detail.strip()})") from None
    try:
        yield tmp / "tree"
    finally:
        subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(tmp / "tree")],
                       capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


def run_in_tree(tree, script: str, *args, what: str) -> dict:
    """Run ``python -c script *args`` in a fresh interpreter on the code of ``tree`` (a
    checkout: ``PYTHONPATH`` and working folder), one thread, no GPU (CPU-seconds are
    measured), and return the JSON object its last stdout line prints; a failure raises
    ``RuntimeError`` naming ``what`` with the end of its stderr."""
    import json
    import os
    import sys

    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1", CUDA_VISIBLE_DEVICES="")
    proc = subprocess.run([sys.executable, "-c", script, *map(str, args)], cwd=tree, env=env,
                          capture_output=True, text=True)
    if proc.returncode:
        raise RuntimeError(f"{what} in {tree} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])
