#!/usr/bin/env bash
# Set up (idempotent) and run the test suite. Benchmarks run once, untimed.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
python -m pytest -q tests "$@"
