"""Per-process CPU time and resident memory from Linux /proc, for the benchmarks."""
from __future__ import annotations

import os
from pathlib import Path

_TICK = os.sysconf('SC_CLK_TCK')
_PAGE = os.sysconf('SC_PAGE_SIZE')


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds the process has used (NaN once it is gone)."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return float('nan')
    return (int(fields[11]) + int(fields[12])) / _TICK


def rss_bytes(pid: int) -> int:
    """Resident set size in bytes (0 once the process is gone)."""
    try:
        return int(Path(f'/proc/{pid}/statm').read_text().split()[1]) * _PAGE
    except OSError:
        return 0
