"""Fixtures of the end-to-end tests: one colcon workspace for the session."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _copy_sources(dst: Path) -> None:
    """Copy the files git knows (tracked and new, not ignored), as a clone would have."""
    files = subprocess.run(['git', 'ls-files', '-co', '--exclude-standard'], cwd=ROOT,
                           check=True, capture_output=True, text=True).stdout.split()
    for rel in files:
        src = ROOT / rel
        if src.is_file():
            target = dst / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)


@pytest.fixture(scope='session')
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A Jazzy-style workspace: the package in src/, built by colcon (this venv's)."""
    colcon = Path(sys.executable).parent / 'colcon'
    if not colcon.exists():
        pytest.fail('colcon is not installed beside this interpreter (requirements.txt)')
    ws = tmp_path_factory.mktemp('ws')
    _copy_sources(ws / 'src' / 'his_control')
    env = dict(os.environ, COLCON_HOME=str(ws / '.colcon'))
    result = subprocess.run([str(colcon), 'build', '--base-paths', 'src'], cwd=ws, env=env,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    return ws
