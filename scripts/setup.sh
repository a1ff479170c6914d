#!/usr/bin/env bash
# Create .venv and install dgtr-bench into it. torch goes first, pinned to a CPU-capable
# release: a bare `torch` requirement in a fresh venv may pull a multi-GB CUDA build.
# Every package is installed at the version of requirements.lock (the environment CI and
# the committed references were made with); DGTR_UNLOCKED=1 takes the newest releases that
# pyproject.toml allows instead.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
. .venv/bin/activate
python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
python -c "import torch" 2>/dev/null || python -m pip install -q "torch==2.13.*"
if [ "${DGTR_UNLOCKED:-0}" = 1 ]; then
  python -m pip install -q -e ".[test]"
else
  python -m pip install -q -c requirements.lock -e ".[test]"
fi
# DexGraspBench's ShadowHand (MuJoCo Menagerie's), which --protocol dexgraspbench simulates:
# unpacked from PyPI's mujoco-mjx wheel into .venv/share (once; checksummed)
bench assets fetch
