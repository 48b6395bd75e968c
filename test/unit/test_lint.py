"""flake8 on every Python file of the project (ament_flake8's line length: 99)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_flake8_clean() -> None:
    result = subprocess.run(
        [sys.executable, '-m', 'flake8', '--max-line-length', '99',
         'his_control', 'test', 'tools', 'bench', 'setup.py'],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
