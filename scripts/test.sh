#!/usr/bin/env bash
# The whole test suite: install (editable, with dev tools), lint, type check, tests.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install --quiet -e ".[dev]"
ruff check perch tests benchmarks
mypy
# ArduPilot SITL tests (tests/test_sitl.py) run when PERCH_SITL_BINARY names the user's
# arducopter binary (docs/mavlink.md, "perch's SITL tests"); perch never builds ArduPilot.
if [ -n "${PERCH_SITL_BINARY:-}" ]; then
    python -m pytest -q
else
    python -m pytest -q --ignore=tests/test_sitl.py
    echo "SITL tests skipped: set PERCH_SITL_BINARY=/path/to/arducopter (docs/mavlink.md)"
fi
