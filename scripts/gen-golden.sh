#!/usr/bin/env bash
# Regenerates tests/golden/ from Gymnasium 1.4.0, installed into a virtualenv of its own.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=.venv-golden
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/pip" install -q gymnasium==1.4.0 numpy
"$venv/bin/python" scripts/gen_golden.py tests/golden
