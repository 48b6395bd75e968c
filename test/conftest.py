"""Shared test helpers: a fresh rclpy context per test on its own domain, spin_until, and
one colcon workspace of the package per session (``workspace``)."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Iterator

import pytest

from his_control.domains import DomainClaim, claim_domain


def _terminated(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f'signal {signum}')


def pytest_configure(config: pytest.Config) -> None:
    """SIGTERM (``timeout``, ``kill``, a CI runner giving up) ends the run like Ctrl-C:
    pytest then runs every fixture's teardown, so no node process a test started outlives
    the run (they run in their own sessions and would not get the signal)."""
    signal.signal(signal.SIGTERM, _terminated)


@pytest.fixture
def domain() -> Iterator[DomainClaim]:
    """A ROS domain id no other his_control process on this machine uses meanwhile."""
    with claim_domain() as claim:
        yield claim


@pytest.fixture
def ros_context(domain: DomainClaim) -> Iterator[object]:
    """An initialised rclpy Context on a private domain, shut down after the test."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain.domain_id)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.fixture
def executor(ros_context: object) -> Iterator[object]:
    """A single-threaded executor on the test's context."""
    from rclpy.executors import SingleThreadedExecutor
    ex = SingleThreadedExecutor(context=ros_context)
    try:
        yield ex
    finally:
        for node in list(ex.get_nodes()):
            ex.remove_node(node)
            node.destroy_node()
        ex.shutdown()


def spin_until(executor: object, predicate: Callable[[], bool], timeout_s: float) -> bool:
    """Spin ``executor`` until ``predicate()`` holds or ``timeout_s`` passes; the result."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=0.01)  # type: ignore[attr-defined]
    return predicate()


def spin_while_progress(executor: object, done: Callable[[], bool],
                        progress: Callable[[], object], stall_s: float) -> bool:
    """Spin ``executor`` until ``done()`` holds, for as long as ``progress()`` keeps changing
    (a count, the newest stamp): False only once it has not changed for ``stall_s``. For a
    wait whose whole length depends on the machine's speed: a slow or loaded machine takes
    longer, a stall fails."""
    while not done():
        seen = progress()
        if not spin_until(executor, lambda seen=seen: done() or progress() != seen,
                          stall_s):
            return False
    return True


class BackgroundExecutor:
    """Nodes spun by a single-threaded executor of their own, on a thread of their own (rclpy
    imported on use: conftest loads without ROS). What their callbacks raise is kept
    (``errors``) for the test to fail on; ``close`` stops the thread and destroys the nodes."""

    def __init__(self, ctx: object, name: str = 'background') -> None:
        from rclpy.executors import SingleThreadedExecutor
        self.executor = SingleThreadedExecutor(context=ctx)
        self.errors: list[BaseException] = []
        self._ctx = ctx
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name=name, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set() and self._ctx.ok():  # type: ignore[attr-defined]
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception as exc:  # noqa: BLE001 (reported by the test)
                if self._ctx.ok():  # type: ignore[attr-defined]
                    self.errors.append(exc)

    def close(self) -> None:
        """Stop the thread, destroy the nodes, shut the executor down."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        for node in list(self.executor.get_nodes()):
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()


# --- a colcon workspace of the package, once per session --------------------------------------

_ROOT = Path(__file__).resolve().parents[1]


def _copy_sources(dst: Path) -> None:
    """Copy the files git knows (tracked and new, not ignored), as a clone would have."""
    files = subprocess.run(['git', 'ls-files', '-co', '--exclude-standard'], cwd=_ROOT,
                           check=True, capture_output=True, text=True).stdout.split()
    for rel in files:
        src = _ROOT / rel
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
