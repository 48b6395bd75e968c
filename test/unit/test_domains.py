"""Domain claims: two claims never share an id, a released id is free again."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from his_control.domains import claim_domain


def test_claims_are_exclusive_across_processes(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('HIS_CONTROL_LOCK_DIR', str(tmp_path))
    with claim_domain(preferred=17) as first:
        assert first.domain_id == 17
        code = ('from his_control.domains import claim_domain; '
                'print(claim_domain(preferred=17).domain_id)')
        other = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                               check=True, env={'HIS_CONTROL_LOCK_DIR': str(tmp_path),
                                                'PATH': '/usr/bin:/bin'})
        assert int(other.stdout) != 17
        with claim_domain(preferred=17) as second:       # same process: flock is per fd
            assert second.domain_id != 17
    with claim_domain(preferred=17) as again:
        assert again.domain_id == 17
