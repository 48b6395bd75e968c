"""A graph's processes end with the process that started them (setpriv --pdeathsig): a job or
test killed by SIGKILL leaves no node running on its domain."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

SCRIPT = '''
import sys, time
from his_control.orchestration.graph import Graph
g = Graph(250, sys.argv[1])
p = g.start_command('sleeper', ['sleep', '600'])
print(p.popen.pid, flush=True)
time.sleep(600)
'''


@pytest.mark.skipif(shutil.which('setpriv') is None, reason='no setpriv (util-linux) here')
def test_a_killed_starter_takes_its_processes_with_it(tmp_path: Path) -> None:
    starter = subprocess.Popen([sys.executable, '-c', SCRIPT, str(tmp_path)],
                               stdout=subprocess.PIPE, text=True)
    try:
        assert starter.stdout is not None
        child = int(starter.stdout.readline())
        # setpriv arms the death signal, then execs: wait until the command runs (killed
        # before that, setpriv would not have armed it yet).
        deadline = time.monotonic() + 30.0           # bounds a failure only
        while _cmdline(child)[:1] != ['sleep'] and time.monotonic() < deadline:
            time.sleep(0.01)
        assert _cmdline(child)[:1] == ['sleep'], _cmdline(child)
        starter.send_signal(signal.SIGKILL)
        starter.wait(timeout=30)
        deadline = time.monotonic() + 30.0           # bounds a failure only
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(child), 'the graph\'s process outlived the one that started it'
    finally:
        if starter.poll() is None:
            starter.kill()
            starter.wait()


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f'/proc/{pid}/cmdline').read_text().split('\0')
    except OSError:
        return []


def _alive(pid: int) -> bool:
    """Running, not a zombie (reaped by init once it exits)."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().split(') ')[1][0] != 'Z'
    except (FileNotFoundError, ProcessLookupError):
        return False
    except OSError:
        return os.path.exists(f'/proc/{pid}')
