#!/usr/bin/env bash
# Starts the web demo on a bundled recording (or the one given): bash scripts/demo.sh [RECORDING] [--port N]
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
exec .venv/bin/python -m app "$@"
