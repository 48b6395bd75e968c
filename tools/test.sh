#!/usr/bin/env bash
# The whole test suite, installing first if needed (what .ci/run calls).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
# Two workers, one per core, each taking whole files (a module's graph stays on one worker):
# most tests wait on other processes, so a serial run keeps about one core busy (30 min of
# CPU in 30 min of wall time; 19 min with two workers).
exec .venv/bin/python -m pytest -q -p no:cacheprovider -n 2 --dist loadfile "$@" test
