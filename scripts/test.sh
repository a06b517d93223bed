#!/usr/bin/env bash
# Set up (if needed) and run the test suite. This is what .ci/run calls.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -x .venv/bin/chico-hrc ] || bash scripts/setup.sh
export MUJOCO_GL="${MUJOCO_GL:-egl}"
exec .venv/bin/python -m pytest -q "$@"
