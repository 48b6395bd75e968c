"""mypy on the package with the project's configuration (setup.cfg: strict on core/)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'setup.cfg'
CORE_SECTION = '[mypy-his_control.core.*]'


def _mypy(args: list[str], cwd: Path, cache: Path) -> subprocess.CompletedProcess[str]:
    pytest.importorskip('mypy', reason='mypy is not installed (requirements.txt pins it)')
    return subprocess.run(
        [sys.executable, '-m', 'mypy', '--cache-dir', str(cache), *args],
        cwd=cwd, capture_output=True, text=True, timeout=600)


def test_mypy_clean(tmp_path: Path) -> None:
    result = _mypy(['--config-file', str(CONFIG), str(ROOT / 'his_control')],
                   ROOT, tmp_path / 'mypy_cache')
    assert result.returncode == 0, result.stdout + result.stderr


def test_core_section_is_strict(tmp_path: Path) -> None:
    """The core section's settings bite: an untyped function in a package the same settings
    treat as core fails, the same function outside it passes."""
    text = CONFIG.read_text()
    assert CORE_SECTION in text
    config = tmp_path / 'setup.cfg'
    config.write_text(text.replace(CORE_SECTION, '[mypy-probe.core.*]'))
    core = tmp_path / 'probe' / 'core'
    core.mkdir(parents=True)
    untyped = 'def half(x):\n    return x / 2\n'
    for path, body in ((tmp_path / 'probe' / '__init__.py', ''),
                       (tmp_path / 'probe' / 'loose.py', untyped),
                       (core / '__init__.py', ''), (core / 'untyped.py', untyped)):
        path.write_text(body)
    result = _mypy(['--config-file', str(config), 'probe'], tmp_path, tmp_path / 'mypy_cache')
    out = result.stdout + result.stderr
    assert result.returncode == 1, out
    assert 'probe/core/untyped.py:1: error' in out and '[no-untyped-def]' in out, out
    assert 'loose.py' not in out, out
