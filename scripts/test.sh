#!/usr/bin/env bash
# The whole test suite: install (editable, with dev tools), lint, type check, tests.
set -euo pipefail
cd "$(dirname "$0")/.."
python -m pip install --quiet -e ".[dev]"
ruff check perch tests benchmarks
mypy
python -m pytest -q
