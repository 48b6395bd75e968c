#!/usr/bin/env bash
# The whole test suite, installing first if needed (what .ci/run calls).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
# One process. `bash tools/test.sh -n 2 --dist loadfile` runs two pytest-xdist workers (about
# 19-22 min instead of 30 here), but under that doubled load some tests still failed (see
# doc/development.md): not the default until they pass there every time.
exec .venv/bin/python -m pytest -q -p no:cacheprovider "$@" test
