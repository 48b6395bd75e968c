#!/usr/bin/env bash
# The whole test suite, installing first if needed (what .ci/run calls).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
exec .venv/bin/python -m pytest -q -p no:cacheprovider "$@" test
