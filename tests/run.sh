#!/usr/bin/env bash
# Install everything the tests need (pip packages into .venv, Debian chromium/chrony/espeak-ng when missing)
# and run the whole test suite. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash deploy/install.sh test
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
exec .venv/bin/python -m pytest -q "$@"
