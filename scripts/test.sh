#!/usr/bin/env bash
# Runs the linter and the default (fast) test suite: bash scripts/test.sh [pytest args]
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
.venv/bin/ruff check .
exec .venv/bin/python -m pytest -q "$@"
