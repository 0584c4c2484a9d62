#!/usr/bin/env bash
# Refreshes the README's screenshot of the debugger, static/debugger.png: runs the browser tests,
# whose screenshot test writes it there only when asked (TOFMOCAP_README_SCREENSHOT=1).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
TOFMOCAP_README_SCREENSHOT=1 exec .venv/bin/python -m pytest -q tests/test_app_browser.py "$@"
