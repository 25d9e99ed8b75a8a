#!/usr/bin/env bash
# The test suite: sets up .venv if needed, then pytest (slow tests need --runslow).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec "${FEDNPG_VENV:-.venv}/bin/python" -m pytest -q "$@"
