#!/usr/bin/env bash
# Install everything into .venv (ROS 2 Jazzy from PyPI wheels, the pinned libraries, this
# package). Safe to run again: it only installs what is missing or changed.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
stamp=.venv/.his_control_installed
want=$(cat requirements.txt setup.py package.xml | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  .venv/bin/python -m pip install --quiet --upgrade pip
  .venv/bin/python -m pip install --quiet -r requirements.txt
  .venv/bin/python -m pip install --quiet -e .
  echo "$want" > "$stamp"
fi
.venv/bin/python -c 'import rclpy, his_control; print("his_control", his_control.__version__, "installed in .venv")'
