"""The real ``ros2`` command line for tests: ros2cli and launch built from their Jazzy sources.

PyPI has no ros2cli: ``../shared/ros2-tools`` builds a venv with them (``install.sh``,
idempotent; ``HIS_ROS2_TOOLS_VENV`` names the venv, default ``~/.cache/his_control/ros2-tools``).
Without that folder (a machine with a real ROS install) the tests that use it skip, with the
reason. The CLI runs from that venv; the package's executables from this one (or from a
colcon workspace built with it), and they meet over DDS on a claimed domain, loopback only.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import pytest
import yaml

from his_control.domains import claim_domain

ROOT = Path(__file__).resolve().parents[1]
TOOLS = ROOT.parent / 'shared' / 'ros2-tools'
VENV = Path(os.environ.get('HIS_ROS2_TOOLS_VENV',
                           Path.home() / '.cache' / 'his_control' / 'ros2-tools'))
CLI_TIMEOUT_S = 120.0
#: A verb that discovers the graph is retried this often on 'Node not found' alone.
GRAPH_TRIES = 4
#: Bounds a failure only (a node start, a discovery, on a loaded machine).
RUN_WAIT_S = 90.0


def tools_venv() -> Path:
    """The tools venv, built if needed; skips the caller where ros2-tools is absent."""
    if not (TOOLS / 'install.sh').is_file():
        pytest.skip(f'{TOOLS} is absent: no ros2 command line to test with (a machine with a '
                    'ROS 2 install runs the real one by hand)')
    # One install at a time: two test sessions (or workers) would build the venv together.
    VENV.parent.mkdir(parents=True, exist_ok=True)
    with open(VENV.parent / f'.{VENV.name}.lock', 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        result = subprocess.run(['bash', str(TOOLS / 'install.sh'), str(VENV)],
                                capture_output=True, text=True, timeout=1800)
    assert result.returncode == 0, result.stdout + result.stderr
    return VENV


class Cli:
    """Runs ``ros2 ...`` from the tools venv on ``domain_id``; as a context manager, stops
    the domain's ros2 daemon at the end.

    ``workspace``: a colcon workspace whose ``install/setup.bash`` is sourced first, as on
    any ROS machine (``AMENT_PREFIX_PATH`` starts at the tools venv: the wheels set none).
    """

    def __init__(self, domain_id: int, workspace: Path | None = None) -> None:
        self.workspace = workspace
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
                        ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                        AMENT_PREFIX_PATH=str(VENV), PYTHONUNBUFFERED='1')
        self.env.pop('PYTHONPATH', None)     # the tools venv has its own packages

    def __enter__(self) -> Cli:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop_daemon()

    def stop_daemon(self) -> None:
        """``ros2 daemon stop`` on this domain: a verb run without ``--no-daemon`` spawns the
        daemon, which outlives the test for two hours and is a node on the domain when the
        next test claims it (CI: a two-host test's check that the root namespace sees no
        node found ``_ros2cli_daemon_<domain>_...``)."""
        self('daemon', 'stop')

    def argv(self, *args: str) -> list[str]:
        """The command line of ``ros2 args...`` (through the workspace's setup, if any)."""
        ros2 = str(VENV / 'bin' / 'ros2')
        if self.workspace is None:
            return [ros2, *args]
        return ['bash', '-c', 'source "$0/install/setup.bash" && exec "$@"',
                str(self.workspace), ros2, *args]

    def __call__(self, *args: str,
                 timeout_s: float = CLI_TIMEOUT_S) -> subprocess.CompletedProcess[str]:
        return subprocess.run(self.argv(*args), env=self.env, capture_output=True, text=True,
                              timeout=timeout_s)

    def graph(self, verb: str, *args: str) -> subprocess.CompletedProcess[str]:
        """A verb that discovers the graph: without the daemon, give discovery time.

        On a loaded machine discovery can take longer than the spin time; the verb then
        refuses before it sends anything ('Node not found'), so that answer alone is retried.
        """
        cmd = (verb, *args[:1], '--no-daemon', '--spin-time', '3', *args[1:])
        for _ in range(GRAPH_TRIES):
            result = self(*cmd)
            if 'Node not found' not in result.stdout + result.stderr:
                break
        return result


@contextlib.contextmanager
def claimed_cli(workspace: Path | None = None) -> Iterator[Cli]:
    """The CLI on a freshly claimed domain (the tools venv built first; skips where
    ros2-tools is absent), its daemon stopped at the end."""
    tools_venv()
    with claim_domain() as claim, Cli(claim.domain_id, workspace) as cli:
        yield cli


class Run:
    """``ros2 ARGS...`` in the background in its own session, logged to a file."""

    def __init__(self, cli: Cli, log: Path, *args: str) -> None:
        self.log = log
        self._out = log.open('w')
        self.proc = subprocess.Popen(cli.argv(*args), env=cli.env, stdout=self._out,
                                     stderr=subprocess.STDOUT, start_new_session=True)

    @classmethod
    def node(cls, cli: Cli, log: Path, exe: str, *ros_args: str) -> Run:
        """``ros2 run his_control EXE --ros-args ROS_ARGS...``."""
        return cls(cli, log, 'run', 'his_control', exe, '--ros-args', *ros_args)

    def text(self) -> str:
        return self.log.read_text(errors='replace')

    def ctrl_c(self, timeout_s: float = 30.0) -> int:
        """SIGINT to the whole process group (what Ctrl-C in a terminal does); its exit code."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
        try:
            return self.proc.wait(timeout_s)
        finally:
            self.kill()

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        self._out.close()


def wait_for(predicate: Callable[[], bool], what: str, *runs: Run) -> None:
    """Until ``predicate()`` (polled), or fail with the logs of ``runs``."""
    deadline = time.monotonic() + RUN_WAIT_S
    while not predicate():
        for r in runs:
            assert r.proc.poll() is None, f'{what}: {r.log.name} exited\n{r.text()}'
        assert time.monotonic() < deadline, \
            f'{what}: not within {RUN_WAIT_S} s\n' + '\n'.join(r.text()[-3000:] for r in runs)
        time.sleep(0.05)


def dumped(dump: str) -> dict[str, Any]:
    """The parameters of a ``ros2 param dump`` (YAML, one node), by dotted name."""
    out: dict[str, Any] = {}

    def walk(mapping: dict[str, Any], prefix: str) -> None:
        for key, value in mapping.items():
            if isinstance(value, dict):
                walk(value, f'{prefix}{key}.')
            else:
                out[prefix + key] = value
    walk(next(iter(yaml.safe_load(dump).values()))['ros__parameters'], '')
    return out


def lifecycle_set(cli: Cli, node: str, transition: str) -> None:
    result = cli.graph('lifecycle', 'set', node, transition)
    assert 'Transitioning successful' in result.stdout, result.stdout + result.stderr
