"""Every benchmark runs in its quick mode (that it runs and prints its table, not how fast)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / 'bench'


#: bench_flood's quick mode runs once, in the test below that also reads its table.
@pytest.mark.parametrize('script', sorted(p.name for p in BENCH.glob('bench_*.py')
                                          if p.name != 'bench_flood.py'))
def test_benchmark_quick_mode(script: str, tmp_path: Path) -> None:
    result = subprocess.run([sys.executable, str(BENCH / script), '--quick'], cwd=tmp_path,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert '|' in result.stdout, 'a benchmark prints a table'


def test_flood_benchmark_floods_the_rig(tmp_path: Path) -> None:
    """bench_flood --quick: the rig lives through each flood and refuses what reaches it (the
    figures themselves are the benchmark's business, not a test's)."""
    result = subprocess.run([sys.executable, str(BENCH / 'bench_flood.py'), '--quick'],
                            cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert '|' in result.stdout, 'a benchmark prints a table'
    rows = {line.split('|')[1].strip(): [c.strip() for c in line.split('|')[2:-1]]
            for line in result.stdout.splitlines() if line.startswith('| ') and
            not line.startswith('| flood')}
    assert set(rows) == {'none', 'nan_command', 'nan_disturbance'}, result.stdout
    assert int(rows['none'][1]) == 0
    for kind in ('nan_command', 'nan_disturbance'):
        sent, refused = float(rows[kind][0]), int(rows[kind][1])
        assert sent > 0 and refused > 0, (kind, result.stdout)
