#!/usr/bin/env python3
"""Benchmark (not a test): does ``sim_rig`` keep its sample rate under an input flood?

``sim_rig`` runs as its own process (default configuration, real time, 200 Hz). Another
process floods one of its inputs as fast as it can up to ``--rate`` messages per second
(default 20 000) for ``--seconds`` (default 10); this script's probe records every
``actuator/state`` sample (reliable, deep queue) and the rig's ``/diagnostics``. Per kind of
flood: the samples stamped inside the flood window per second against the nominal rate
(goal: at least 95 %), the longest gap between two consecutive sample stamps, the rig's
overruns (samples it had to skip to catch up with real time), the messages the flooder sent
and the rig refused, and the CPU use of the rig and the flooder (% of one core).

Kinds: ``none`` (no flood, the reference), ``nan_command`` (JointState his_motor velocity
NaN on ``actuator/speed_cmd``), ``nan_disturbance`` (WrenchStamped torque.x NaN on
``disturbance/roll_moment``), ``malformed_command`` (JointState whose names lack his_motor),
``future_command`` (200 rad/s stamped 20 s ahead).

    .venv/bin/python bench/bench_flood.py --quick          # 2 s floods, 5 000 msg/s
    .venv/bin/python bench/bench_flood.py                  # 10 s floods, 20 000 msg/s
    .venv/bin/python bench/bench_flood.py --kinds nan_command --rate 40000
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from procstat import cpu_seconds  # noqa: E402

KINDS = ('none', 'nan_command', 'nan_disturbance', 'malformed_command', 'future_command')
NOMINAL_HZ = 200.0
NS = 1_000_000_000


def flood(kind: str, rate: float, seconds: float) -> None:
    """The flooder process: publish ``kind`` at up to ``rate``/s for ``seconds``; print the
    count sent. Waits for a subscriber first (the rig), so no message goes to nobody."""
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState

    from his_control.ros.msgs import STATE_QOS, joint_state

    rclpy.init()
    node = rclpy.create_node('flooder')
    if kind == 'nan_disturbance':
        topic, cls = 'disturbance/roll_moment', WrenchStamped
    else:
        topic, cls = 'actuator/speed_cmd', JointState
    pub = node.create_publisher(cls, topic, STATE_QOS)
    deadline = time.monotonic() + 30.0
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    print('ready', flush=True)
    sys.stdin.readline()                     # the probe says go
    now = node.get_clock().now().nanoseconds
    if kind == 'nan_disturbance':
        msg = WrenchStamped()
        msg.header.stamp = joint_state(now, [], [], [], []).header.stamp
        msg.wrench.torque.x = math.nan
    elif kind == 'malformed_command':
        msg = joint_state(now, ['motor'], [0.0], [200.0], [0.0])
    elif kind == 'future_command':
        msg = joint_state(now + 20 * NS, ['his_motor'], [0.0], [200.0], [0.0])
    else:
        msg = joint_state(now, ['his_motor'], [0.0], [math.nan], [0.0])
    sent = 0
    start = time.monotonic()
    period = 1.0 / rate
    publish = pub.publish
    while True:
        elapsed = time.monotonic() - start
        if elapsed >= seconds:
            break
        due = int(elapsed / period) + 1
        while sent < due:
            publish(msg)
            sent += 1
        if sent >= due:
            time.sleep(max(0.0, sent * period - (time.monotonic() - start)))
    print(f'sent {sent} {time.monotonic() - start:.3f}', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def measure(kind: str, rate: float, seconds: float, work: Path,
            executor_kind: str | None) -> dict[str, float]:
    """One rig, one flood of ``kind``; its figures."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from his_control.ros.graph import Graph, free_domain_id
    from his_control.ros.msgs import stamp_to_ns
    from his_control.ros.runner import make_executor

    domain = free_domain_id()
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED='1')
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('flood_probe', context=ctx)
    stamps: list[int] = []
    diag: dict[str, str] = {}

    def on_diag(msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == 'sim_rig: rig':
                diag.update({kv.key: kv.value for kv in status.values})
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                     reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(JointState, 'actuator/state',
                             lambda m: stamps.append(stamp_to_ns(m.header.stamp)), qos)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, qos)
    executor = make_executor('single', ctx)
    executor.add_node(node)

    def spin_for(s: float) -> None:
        end = time.monotonic() + s
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))
    flooder = None
    try:
        with Graph(domain, work / f'logs_{kind}', env=env) as graph:
            params = {} if executor_kind is None else {'executor': executor_kind}
            rig = graph.start('sim_rig', params=params)
            deadline = time.monotonic() + 60.0
            while len(stamps) < 200 or 'malformed_messages' not in diag:
                if time.monotonic() > deadline or not rig.alive():
                    raise RuntimeError(f'sim_rig did not start:\n{rig.log_tail()}')
                spin_for(0.1)
            if kind != 'none':
                flooder = subprocess.Popen(
                    [sys.executable, __file__, '--flood', kind, '--rate', str(rate),
                     '--seconds', str(seconds)], stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE, text=True, env=env, start_new_session=True)
                assert flooder.stdout is not None and flooder.stdin is not None
                if flooder.stdout.readline().strip() != 'ready':
                    raise RuntimeError('the flooder did not start')
            before = dict(diag)
            cpu0 = (cpu_seconds(rig.popen.pid),
                    cpu_seconds(flooder.pid) if flooder else 0.0)
            t0 = time.time_ns()
            if flooder is not None:
                flooder.stdin.write('go\n')
                flooder.stdin.flush()
            spin_for(seconds)
            t1 = time.time_ns()
            cpu1 = (cpu_seconds(rig.popen.pid),
                    cpu_seconds(flooder.pid) if flooder else 0.0)
            sent = 0
            if flooder is not None:
                out, _ = flooder.communicate(timeout=30.0)
                sent = int(out.split()[1]) if out.startswith('sent') else 0
            spin_for(2.5)                       # the last samples and a diagnostics message
            if not rig.alive():
                raise RuntimeError(f'sim_rig died under the flood:\n{rig.log_tail()}')
    finally:
        if flooder is not None and flooder.poll() is None:
            flooder.kill()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    inside = np.array(sorted({s for s in stamps if t0 <= s < t1}), dtype=np.int64)
    span_s = (t1 - t0) / NS
    gaps = np.diff(np.concatenate(([t0], inside, [t1]))) / 1e6

    def counter(key: str) -> int:
        return int(diag.get(key, 0)) - int(before.get(key, 0))
    refused = sum(counter(k) for k in ('commands_rejected', 'disturbances_rejected',
                                       'malformed_messages'))
    return {'samples_per_s': inside.size / span_s,
            'percent': 100.0 * inside.size / span_s / NOMINAL_HZ,
            'max_gap_ms': float(np.max(gaps)), 'overruns': counter('overruns'),
            'sent_per_s': sent / seconds, 'refused': refused,
            'rig_cpu': 100.0 * (cpu1[0] - cpu0[0]) / span_s,
            'flood_cpu': 100.0 * (cpu1[1] - cpu0[1]) / span_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true', help='2 s floods of 5 000 msg/s')
    parser.add_argument('--rate', type=float, default=20000.0, help='flood messages/s')
    parser.add_argument('--seconds', type=float, default=10.0, help='flood duration')
    parser.add_argument('--kinds', default=','.join(KINDS))
    parser.add_argument('--executor', default=None, help='sim_rig executor (default: its '
                        'own default)')
    parser.add_argument('--flood', default=None, help=argparse.SUPPRESS)
    opts = parser.parse_args()
    if opts.flood:
        flood(opts.flood, opts.rate, opts.seconds)
        return
    if opts.quick:
        opts.rate, opts.seconds = 5000.0, 2.0
        opts.kinds = 'none,nan_command,nan_disturbance'
    kinds = [k for k in opts.kinds.split(',') if k]
    bad = [k for k in kinds if k not in KINDS]
    if bad:
        parser.error(f'unknown kind {", ".join(bad)}; known: {", ".join(KINDS)}')
    print(f'# sim_rig under an input flood: {os.cpu_count()} cores, {opts.seconds:g} s '
          f'floods of up to {opts.rate:g} msg/s, nominal {NOMINAL_HZ:g} samples/s, goal '
          f'95 %; executor {opts.executor or "default"}\n')
    print('| flood | sent msg/s | refused | samples/s | % of nominal | longest gap ms | '
          'overruns | CPU % rig | CPU % flooder |')
    print('|---|---|---|---|---|---|---|---|---|')
    with tempfile.TemporaryDirectory(prefix='bench_flood_') as tmp:
        for kind in kinds:
            f = measure(kind, opts.rate, opts.seconds, Path(tmp), opts.executor)
            print(f'| {kind} | {f["sent_per_s"]:.0f} | {f["refused"]} | '
                  f'{f["samples_per_s"]:.1f} | {f["percent"]:.1f} | {f["max_gap_ms"]:.1f} | '
                  f'{f["overruns"]} | {f["rig_cpu"]:.0f} | {f["flood_cpu"]:.0f} |', flush=True)


if __name__ == '__main__':
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    main()
