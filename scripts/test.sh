#!/usr/bin/env bash
# The whole test suite: install (editable, with dev tools), lint, type check, tests.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install --quiet -e ".[dev]"
ruff check perch tests benchmarks
mypy
# ArduPilot SITL tests (tests/test_sitl.py) run when PERCH_SITL_BINARY names the user's
# arducopter binary (docs/mavlink.md, "perch's SITL tests"); PX4 SIH tests (tests/test_px4.py)
# when PERCH_PX4_BINARY names the user's PX4 SITL px4 binary (docs/mavlink.md, "PX4").
# perch never builds ArduPilot or PX4.
ignore=()
if [ -z "${PERCH_SITL_BINARY:-}" ]; then
    ignore+=(--ignore=tests/test_sitl.py)
fi
if [ -z "${PERCH_PX4_BINARY:-}" ]; then
    ignore+=(--ignore=tests/test_px4.py)
fi
python -m pytest -q "${ignore[@]}"
if [ -z "${PERCH_SITL_BINARY:-}" ]; then
    echo "SITL tests skipped: set PERCH_SITL_BINARY=/path/to/arducopter (docs/mavlink.md)"
fi
if [ -z "${PERCH_PX4_BINARY:-}" ]; then
    echo "PX4 tests skipped: set PERCH_PX4_BINARY=/path/to/PX4-Autopilot/build/px4_sitl_default/bin/px4 (docs/mavlink.md)"
fi
