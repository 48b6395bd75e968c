"""Domain claims: two claims never share an id, a released id is free again."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from his_control.domains import FIRST_ID, LAST_ID, claim_domain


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


def test_a_process_goes_round_every_id_before_it_gets_one_back(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Claims one after another (a test session: each test claims, then releases) get a
    different id each time until every id was used once: what a test left on its domain
    (a daemon, a participant whose lease has not ended) is not on the next test's."""
    monkeypatch.setenv('HIS_CONTROL_LOCK_DIR', str(tmp_path))
    seen = []
    for _ in range(LAST_ID - FIRST_ID + 1):
        with claim_domain() as claim:
            seen.append(claim.domain_id)
    assert sorted(seen) == list(range(FIRST_ID, LAST_ID + 1))
    with claim_domain() as claim:
        assert claim.domain_id == seen[0]          # round again, in the same order
    with claim_domain(preferred=seen[5]) as claim:   # a preferred id does not move it
        assert claim.domain_id == seen[5]
    with claim_domain() as claim:
        assert claim.domain_id == seen[1]
