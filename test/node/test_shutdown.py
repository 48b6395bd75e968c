"""Ctrl-C on every node executable: exit 0, promptly, and not a word of error.

rclpy's own signal handlers shut the context down from the signal while a callback may be
running: about 1 shutdown in 6 logged ``[FATAL] ... Exception in 'timers' callback: Failed to
publish: publisher's context is invalid`` with a traceback, and once in about 35 an
``lvdt_driver`` had not exited 10 s after SIGINT. Here each executable runs ``RUNS`` times
(``HIS_SHUTDOWN_RUNS``, default 4: 32 shutdowns, which the old 1-in-6 race fails with
99.7 % probability; 10 for a longer check), a few at a time, each in its own namespace: once
it answers a parameter service call (it spins), and after a short random wait so the signal
lands anywhere in its work, it gets SIGINT and must exit 0 within ``EXIT_S`` with no
'FATAL', 'Traceback' or 'Exception' in its output. SIGTERM is checked once per executable.
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from rcl_interfaces.srv import ListParameters  # noqa: E402

from his_control.ros.runner import DUPLICATE_S, StopRequest  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
BAG = ROOT / 'bags' / 'reference' / 'passive_step'
RUNS = int(os.environ.get('HIS_SHUTDOWN_RUNS', '4'))
PARALLEL = 2           # a loaded 2-core machine: more in parallel starve each other
#: From SIGINT to exit: the bound the issue saw broken (an lvdt_driver still running 10 s
#: after SIGINT). The interpreter's and Fast DDS's teardown take up to ~2 s of it on a
#: loaded 2-core machine; the spin loop itself ends within 0.1 s.
EXIT_S = 10.0
#: From start to the first answer (imports, model files, discovery) on a loaded machine.
READY_S = 90.0
BAD_WORDS = ('FATAL', 'Traceback', 'Exception')

#: executable -> (its arguments, the node that answers the parameter call)
EXECUTABLES: dict[str, tuple[list[str], str]] = {
    'sim_rig': ([], 'sim_rig'),
    'lvdt_driver': (['-r', '__node:=lvdt_left'], 'lvdt_left'),
    'roll_estimator': ([], 'roll_estimator'),
    'lqr_controller': (['-p', 'autostart:=true', '-p', 'mode:=active'], 'lqr_controller'),
    'fvi_sweep': (['-p', 'output_dir:={tmp}/fvi'], 'fvi_sweep'),
    # No IIO device here: each reports it on /diagnostics and lives (unconfigured).
    'pressure_sensors': ([], 'pressure_sensors'),
    'roll_actuator': ([], 'roll_actuator'),
    # Unconfigured (no drive on this machine): stop() has nothing open to stop.
    'motor_drive': ([], 'motor_drive'),
    'mcap_recorder': (['-p', 'all_topics:=true', '-p', 'output:={tmp}/bag{i}'],
                      'mcap_recorder'),
    'bag_player': (['-p', f'bag:={BAG}', '-p', 'loop:=true', '-p', 'delay_s:=0.0'],
                   'bag_player'),
    # The whole loop in one process: every node busy (200 Hz samples, estimates, commands).
    'control_loop': ([], 'lqr_controller'),
}


def _env(domain_id: int) -> dict[str, str]:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
                ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')


class Ready:
    """Asks ``<ns>/<node>/list_parameters`` until it answers: proof that the node spins."""

    def __init__(self, ctx: Any, name: str) -> None:
        from rclpy.executors import SingleThreadedExecutor
        self.node = rclpy.create_node(name, context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)

    def wait(self, fqn: str, proc: subprocess.Popen[str], timeout_s: float) -> bool:
        client = self.node.create_client(ListParameters, f'{fqn}/list_parameters')
        try:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline and proc.poll() is None:
                if not spin_until(self.executor, client.service_is_ready, 0.5):
                    continue
                future = client.call_async(ListParameters.Request())
                if spin_until(self.executor, future.done, 5.0) and future.result() is not None:
                    return True
            return False
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()


def _run_once(ctx: Any, exe: str, i: int, env: dict[str, str], tmp: Path, sig: int,
              seed: float) -> str:
    """Start, wait until it spins, signal, wait for the exit; '' or what went wrong."""
    ready = Ready(ctx, f'shutdown_probe_{i}')
    try:
        return _start_and_stop(ready, exe, i, env, tmp, sig, random.Random(seed))
    finally:
        ready.close()


def _start_and_stop(ready: Ready, exe: str, i: int, env: dict[str, str], tmp: Path,
                    sig: int, rng: random.Random) -> str:
    args, node = EXECUTABLES[exe]
    ns = f'/{exe}_{i}'
    argv = [str(BIN / exe), '--ros-args', '-r', f'__ns:={ns}',
            *[a.format(tmp=tmp, i=i) for a in args]]
    log = tmp / f'{exe}_{i}.log'
    with open(log, 'w') as out:
        proc = subprocess.Popen(argv, env=env, stdout=out, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True)
        try:
            if not ready.wait(f'{ns}/{node}', proc, READY_S):
                return f'{exe} #{i} never answered (rc {proc.poll()}): {log.read_text()}'
            time.sleep(rng.uniform(0.0, 1.0))      # the signal lands anywhere in the work
            t0 = time.monotonic()
            proc.send_signal(sig)
            try:
                rc = proc.wait(timeout=EXIT_S)
            except subprocess.TimeoutExpired:
                return f'{exe} #{i}: still running {EXIT_S:.0f} s after {sig!r}'
            took = time.monotonic() - t0
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    text = log.read_text()
    bad = [w for w in BAD_WORDS if w in text]
    if rc != 0 or bad:
        return f'{exe} #{i}: exit {rc} after {took:.2f} s, {bad}: {text[-2000:]}'
    return ''


@pytest.mark.parametrize('exe', list(EXECUTABLES))
def test_sigint_exits_0_silently_every_time(exe: str, ros_context: Any,
                                            tmp_path: Path) -> None:
    env = _env(ros_context.get_domain_id())
    rng = random.Random(sum(map(ord, exe)))
    signals = [signal.SIGINT] * RUNS + [signal.SIGTERM]
    # Each run has its own probe node and executor (one per thread).
    with ThreadPoolExecutor(max_workers=PARALLEL) as pool:
        futures = [pool.submit(_run_once, ros_context, exe, i, env, tmp_path, sig,
                               rng.random()) for i, sig in enumerate(signals)]
        failures = [f.result() for f in futures]
    failures = [f for f in failures if f]
    assert failures == [], '\n\n'.join(failures)


def test_stop_request_only_notes_a_signal_while_spinning() -> None:
    """Python runs a signal handler inside whatever callback is running: while spinning the
    handler must not raise there; before the spin (building the nodes) and on a second
    signal it raises KeyboardInterrupt, the ordinary way out."""
    stop = StopRequest()
    with pytest.raises(KeyboardInterrupt):
        stop(signal.SIGINT, None)                # still building the nodes
    now = [100.0]
    stop = StopRequest(clock=lambda: now[0])
    stop.spinning = True
    stop(signal.SIGTERM, None)                   # noted, nothing raised
    assert stop.requested
    # Ctrl-C under ros2 launch: the terminal's SIGINT and launch's own, a moment apart.
    now[0] += 0.5
    stop(signal.SIGINT, None)                    # the same request: ignored
    now[0] += DUPLICATE_S
    with pytest.raises(KeyboardInterrupt):
        stop(signal.SIGINT, None)                # a second one while stopping


def test_stop_request_installs_and_restores_the_handlers() -> None:
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    stop = StopRequest()
    stop.install()
    stop.install()                               # again (after a node put its own in)
    try:
        assert signal.getsignal(signal.SIGINT) is stop
        assert signal.getsignal(signal.SIGTERM) is stop
    finally:
        stop.restore()
    assert {sig: signal.getsignal(sig) for sig in before} == before
