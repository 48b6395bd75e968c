#!/usr/bin/env python3
"""Benchmark (not a test): do ``sim_rig`` and the loop keep their rate under an input flood?

``--graph rig``: ``sim_rig`` alone, its own process (default configuration, real time,
200 Hz). ``--graph loop``: the whole loop, five processes (rig, two drivers, estimator,
controller active), as ``bench_loop`` starts it; ``--graph composed``: the same five nodes in
one ``control_loop`` process (one DDS participant, one executor). Another process floods one
input as fast as it can up to ``--rate`` messages per second (default 20 000) for
``--seconds`` (default 10); this script's probe records every ``actuator/state`` sample
(reliable, deep queue), the
commands' sources (``actuator/speed_cmd/source``: the sample each command was made from)
and ``/diagnostics``. Per kind of flood: the rig's samples stamped inside the flood window
per second against the nominal rate (goal: at least 95 %), the longest gap between two
consecutive sample stamps, the rig's overruns (samples it had to skip to catch up with real
time), with the loop the samples that got a command per second, the messages the flooder
sent and the nodes refused, and the CPU use of the graph and the flooder (% of one core).

Kinds: ``none`` (no flood, the reference), ``nan_command`` (JointState his_motor velocity
NaN on ``actuator/speed_cmd``: rig and estimator), ``nan_disturbance`` (WrenchStamped
torque.x NaN on ``disturbance/roll_moment``: rig), ``malformed_command`` (JointState whose
names lack his_motor), ``future_command`` (200 rad/s stamped 20 s ahead), and with the loop
``bad_raw`` (Vector3Stamped in another frame on ``lvdt/left/raw``: a driver),
``nan_displacement`` (PointStamped NaN on ``lvdt/left/displacement``: the estimator),
``nan_estimate`` (JointState NaN on ``roll/estimate``: the controller).

    .venv/bin/python bench/bench_flood.py --quick          # rig, 2 s floods, 5 000 msg/s
    .venv/bin/python bench/bench_flood.py                  # rig, 10 s floods, 20 000 msg/s
    .venv/bin/python bench/bench_flood.py --graph loop     # the loop, every kind
    .venv/bin/python bench/bench_flood.py --graph composed --nice 19   # control_loop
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
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
from procstat import cpu_seconds  # noqa: E402

from his_control.orchestration.description import LOOP as SUITE  # noqa: E402
from his_control.core.units import NS  # noqa: E402

RIG_KINDS = ('none', 'nan_command', 'nan_disturbance', 'malformed_command', 'future_command')
KINDS = RIG_KINDS + ('bad_raw', 'nan_displacement', 'nan_estimate')
NOMINAL_HZ = 200.0


def flood(kind: str, rate: float, seconds: float) -> None:
    """The flooder process: publish ``kind`` at up to ``rate``/s for ``seconds``; print the
    count sent. Waits for a subscriber first (the rig), so no message goes to nobody."""
    import rclpy
    from geometry_msgs.msg import PointStamped, Vector3Stamped, WrenchStamped
    from sensor_msgs.msg import JointState

    from his_control.ros.msgs import STATE_QOS, joint_state

    rclpy.init()
    node = rclpy.create_node('flooder')
    topic, cls = {'nan_disturbance': ('disturbance/roll_moment', WrenchStamped),
                  'bad_raw': ('lvdt/left/raw', Vector3Stamped),
                  'nan_displacement': ('lvdt/left/displacement', PointStamped),
                  'nan_estimate': ('roll/estimate', JointState)}.get(
        kind, ('actuator/speed_cmd', JointState))
    pub = node.create_publisher(cls, topic, STATE_QOS)
    deadline = time.monotonic() + 30.0
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    print('ready', flush=True)
    sys.stdin.readline()                     # the probe says go
    now = node.get_clock().now().nanoseconds
    stamp = joint_state(now, [], [], [], []).header.stamp
    if kind == 'nan_disturbance':
        msg = WrenchStamped()
        msg.header.stamp = stamp
        msg.wrench.torque.x = math.nan
    elif kind == 'bad_raw':
        msg = Vector3Stamped()
        msg.header.stamp = stamp
        msg.header.frame_id = 'not_lvdt_left'
    elif kind == 'nan_displacement':
        msg = PointStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = 'lvdt_left'
        msg.point.z = math.nan
    elif kind == 'nan_estimate':
        msg = joint_state(now, ['roll', 'estimate_valid', 'x1', 'x2', 'd'],
                          [math.nan, 1.0, math.nan, 0.0, 0.0], [0.0] * 5, [0.0] * 5)
        msg.header.frame_id = 'base_link'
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


def start_graph(graph: Any, which: str, work: Path, executor_kind: str | None) -> dict[str, Any]:
    """Start the rig alone or the whole loop; {name: NodeProcess}."""
    common = {} if executor_kind is None else {'executor': executor_kind}
    if which == 'rig':
        return {'sim_rig': graph.start('sim_rig', params=common)}
    import yaml

    from his_control.orchestration.description import start_loop
    params = work / 'loop.yaml'
    params.write_text(yaml.safe_dump({
        **{n: {'ros__parameters': dict(common)} for n in SUITE},
        'lqr_controller': {'ros__parameters': {**common, 'autostart': True, 'mode': 'active',
                                               'publish_command_source': True}}}))
    if which == 'composed':
        return {'control_loop': graph.start('control_loop', params_files=[params])}
    return start_loop(graph, names=SUITE, params_files=[params])


#: /diagnostics counters of refused input, summed per status name.
REFUSED_KEYS = ('commands_rejected', 'disturbances_rejected', 'malformed_messages',
                'future_samples_refused', 'stamps_refused_future', 'estimates_dropped_stale',
                'estimates_refused_future', 'samples_refused')


def measure(kind: str, rate: float, seconds: float, work: Path, which: str,
            executor_kind: str | None, nice: int) -> dict[str, float]:
    """One graph, one flood of ``kind``; its figures."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState, TimeReference

    from his_control.orchestration.graph import Graph, free_domain_id
    from his_control.ros.msgs import stamp_to_ns
    from his_control.ros.runner import make_executor

    domain = free_domain_id()
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED='1')
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('flood_probe', context=ctx)
    stamps: list[int] = []
    sources: list[int] = []
    diag: dict[str, dict[str, str]] = {}

    def on_diag(msg: DiagnosticArray) -> None:
        for status in msg.status:
            diag[status.name] = {kv.key: kv.value for kv in status.values}
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                     reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(JointState, 'actuator/state',
                             lambda m: stamps.append(stamp_to_ns(m.header.stamp)), qos)
    node.create_subscription(TimeReference, 'actuator/speed_cmd/source',
                             lambda m: sources.append(stamp_to_ns(m.time_ref)), qos)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, qos)
    # Each loop node's own output rate, from topics that no flood kind writes to (the probe
    # would otherwise be flooded too): the estimator's covariance (one per estimate) and the
    # right driver's displacements (the left one's unless that topic is the one flooded).
    outputs: dict[str, list[int]] = {'estimates': [], 'lvdt_right': [], 'lvdt_left': []}
    if which != 'rig':
        from geometry_msgs.msg import PointStamped
        from std_msgs.msg import Float64MultiArray

        from his_control.ros.msgs import SENSOR_QOS
        node.create_subscription(Float64MultiArray, 'roll/estimate/covariance',
                                 lambda m: outputs['estimates'].append(time.time_ns()), qos)
        for side in ('left', 'right'):
            if side == 'left' and kind == 'nan_displacement':
                continue
            node.create_subscription(
                PointStamped, f'lvdt/{side}/displacement',
                lambda m, side=side: outputs[f'lvdt_{side}'].append(
                    stamp_to_ns(m.header.stamp)), SENSOR_QOS)
    executor = make_executor('single', ctx)
    executor.add_node(node)

    def spin_for(s: float) -> None:
        end = time.monotonic() + s
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))
    flooder = None
    try:
        with Graph(domain, work / f'logs_{which}_{kind}', env=env) as graph:
            procs = start_graph(graph, which, work, executor_kind)
            deadline = time.monotonic() + 60.0
            while len(stamps) < 200 or 'sim_rig: rig' not in diag or \
                    (which != 'rig' and (len(sources) < 200 or len(diag) < 5)):
                dead = [n for n, pr in procs.items() if not pr.alive()]
                if time.monotonic() > deadline or dead:
                    raise RuntimeError(f'{which} did not start: {dead}')
                spin_for(0.1)
            if kind != 'none':
                flooder = subprocess.Popen(
                    ['nice', '-n', str(nice), sys.executable, __file__, '--flood', kind,
                     '--rate', str(rate),
                     '--seconds', str(seconds)], stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE, text=True, env=env, start_new_session=True)
                assert flooder.stdout is not None and flooder.stdin is not None
                if flooder.stdout.readline().strip() != 'ready':
                    raise RuntimeError('the flooder did not start')
            before = {k: dict(v) for k, v in diag.items()}
            pids = [pr.popen.pid for pr in procs.values()]
            cpu0 = (sum(cpu_seconds(pid) for pid in pids),
                    cpu_seconds(flooder.pid) if flooder else 0.0)
            t0 = time.time_ns()
            if flooder is not None:
                flooder.stdin.write('go\n')
                flooder.stdin.flush()
            spin_for(seconds)
            t1 = time.time_ns()
            cpu1 = (sum(cpu_seconds(pid) for pid in pids),
                    cpu_seconds(flooder.pid) if flooder else 0.0)
            sent = 0
            if flooder is not None:
                out, _ = flooder.communicate(timeout=30.0)
                sent = int(out.split()[1]) if out.startswith('sent') else 0
            spin_for(2.5)                       # the last samples and a diagnostics message
            dead = [n for n, pr in procs.items() if not pr.alive()]
            if dead:
                raise RuntimeError(f'{", ".join(dead)} died under the flood')
    finally:
        if flooder is not None and flooder.poll() is None:
            flooder.kill()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    span_s = (t1 - t0) / NS
    inside = np.array(sorted({s for s in stamps if t0 <= s < t1}), dtype=np.int64)
    gaps = np.diff(np.concatenate(([t0], inside, [t1]))) / 1e6
    commanded = len({s for s in sources if t0 <= s < t1})

    def counter(status: str, key: str) -> int:
        return int(diag.get(status, {}).get(key, 0)) - \
            int(before.get(status, {}).get(key, 0))
    refused = sum(counter(st, k) for st in diag for k in REFUSED_KEYS)

    def rate(name: str) -> float:
        if which == 'rig' or (name == 'lvdt_left' and kind == 'nan_displacement'):
            return math.nan
        return len({s for s in outputs[name] if t0 <= s < t1}) / span_s
    return {'samples_per_s': inside.size / span_s,
            'percent': 100.0 * inside.size / span_s / NOMINAL_HZ,
            'commanded_per_s': commanded / span_s if which != 'rig' else math.nan,
            'estimates_per_s': rate('estimates'), 'left_per_s': rate('lvdt_left'),
            'right_per_s': rate('lvdt_right'),
            'max_gap_ms': float(np.max(gaps)), 'overruns': counter('sim_rig: rig', 'overruns'),
            'sent_per_s': sent / seconds, 'refused': refused,
            'graph_cpu': 100.0 * (cpu1[0] - cpu0[0]) / span_s,
            'flood_cpu': 100.0 * (cpu1[1] - cpu0[1]) / span_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true', help='rig, 2 s floods of 5 000 msg/s')
    parser.add_argument('--graph', choices=('rig', 'loop', 'composed'), default='rig')
    parser.add_argument('--rate', type=float, default=20000.0, help='flood messages/s')
    parser.add_argument('--seconds', type=float, default=10.0, help='flood duration')
    parser.add_argument('--kinds', default=None, help='comma-separated (default: all for '
                        'the graph)')
    parser.add_argument('--executor', default=None, help='the nodes\' executor (default: '
                        'their own default)')
    parser.add_argument('--nice', type=int, default=0, help='niceness of the flooder: with '
                        'the graph on the same cores its own CPU is taken from the nodes; on '
                        'a rig the flood comes from elsewhere (default %(default)s)')
    parser.add_argument('--flood', default=None, help=argparse.SUPPRESS)
    opts = parser.parse_args()
    if opts.flood:
        flood(opts.flood, opts.rate, opts.seconds)
        return
    if opts.quick:
        opts.rate, opts.seconds = 5000.0, 2.0
        opts.kinds = opts.kinds or 'none,nan_command,nan_disturbance'
    default = RIG_KINDS if opts.graph == 'rig' else KINDS
    kinds = [k for k in (opts.kinds or ','.join(default)).split(',') if k]
    bad = [k for k in kinds if k not in KINDS]
    if bad:
        parser.error(f'unknown kind {", ".join(bad)}; known: {", ".join(KINDS)}')
    load = os.getloadavg()[0]
    print(f'# {opts.graph} under an input flood: {os.cpu_count()} cores (load average '
          f'{load:.1f} at start), {opts.seconds:g} s floods of up to {opts.rate:g} msg/s, '
          f'nominal {NOMINAL_HZ:g} samples/s, goal 95 %; executor '
          f'{opts.executor or "default"}; flooder nice {opts.nice}\n')
    print('| flood | sent msg/s | refused | rig samples/s | % of nominal | left, right '
          'displacements/s | estimates/s | commanded/s | longest gap ms | overruns | '
          'CPU % graph | CPU % flooder |')
    print('|---|---|---|---|---|---|---|---|---|---|---|---|')
    with tempfile.TemporaryDirectory(prefix='bench_flood_') as tmp:
        for kind in kinds:
            f = measure(kind, opts.rate, opts.seconds, Path(tmp), opts.graph, opts.executor,
                        opts.nice)

            def fig(key: str) -> str:
                return 'n/a' if math.isnan(f[key]) else f'{f[key]:.1f}'
            print(f'| {kind} | {f["sent_per_s"]:.0f} | {f["refused"]} | '
                  f'{f["samples_per_s"]:.1f} | {f["percent"]:.1f} | '
                  f'{fig("left_per_s")}, {fig("right_per_s")} | {fig("estimates_per_s")} | '
                  f'{fig("commanded_per_s")} | '
                  f'{f["max_gap_ms"]:.1f} | {f["overruns"]} | {f["graph_cpu"]:.0f} | '
                  f'{f["flood_cpu"]:.0f} |', flush=True)


if __name__ == '__main__':
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    main()
