"""Every benchmark runs in its quick mode (that it runs and prints its table, not how fast)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / 'bench'


@pytest.mark.parametrize('script', sorted(p.name for p in BENCH.glob('bench_*.py')))
def test_benchmark_quick_mode(script: str, tmp_path: Path) -> None:
    result = subprocess.run([sys.executable, str(BENCH / script), '--quick'], cwd=tmp_path,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert '|' in result.stdout, 'a benchmark prints a table'
