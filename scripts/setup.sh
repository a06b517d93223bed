#!/usr/bin/env bash
# Create .venv and install chico-hrc (editable) with the CPU build of torch pinned; the ray
# extra too, so that the Ray tests (skipped without it) run in CI.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -c constraints-cpu.txt -e ".[test,zoo,ray]"
