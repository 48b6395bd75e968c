"""lvdt_driver with real rclpy: the three backends, faults on topics, parameter changes."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from his_control.core.units import NS
from his_control.core.errors import ConfigError
from his_control.ros.lvdt_driver import LvdtDriverNode
from his_control.ros.msgs import SENSOR_QOS, STATE_QOS, ns_to_stamp, stamp_to_ns
from his_control.ros.sim_rig import SimRigNode

from conftest import spin_until  # test/conftest.py: pytest puts test/ on sys.path

PERIOD_NS = NS // 200
T0_NS = 1_700_000_000 * NS


def start_driver(ctx: Any, executor: Any, params: dict[str, Any],
                 name: str | None = None) -> LvdtDriverNode:
    """An lvdt_driver node on the test's context, spun by ``executor``."""
    cli = ['--ros-args', '-r', f'__node:={name}'] if name else None
    node = LvdtDriverNode(context=ctx, cli_args=cli,
                          parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    executor.add_node(node)
    return node


class Probe:
    """The rest of the graph: feeds raw samples, records displacements and diagnostics."""

    def __init__(self, ctx: Any, executor: Any, side: str) -> None:
        self.node = Node('probe', context=ctx)
        executor.add_node(self.node)
        self.raw = self.node.create_publisher(Vector3Stamped, f'lvdt/{side}/raw', SENSOR_QOS)
        self.points: list[PointStamped] = []
        self.statuses: list[DiagnosticStatus] = []
        self.stamped: list[tuple[int, DiagnosticStatus]] = []   # (array stamp, status)
        self.node.create_subscription(PointStamped, f'lvdt/{side}/displacement',
                                      self.points.append, SENSOR_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                      STATE_QOS)
        self.side = side

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.statuses.extend(msg.status)
        self.stamped.extend((stamp_to_ns(msg.header.stamp), s) for s in msg.status)

    def connected(self, driver: LvdtDriverNode) -> bool:
        return driver.pub.get_subscription_count() > 0 and \
            driver.pub_diag.get_subscription_count() > 0

    def mine(self) -> list[DiagnosticStatus]:
        # the driver's own status, '<node>: sensor' (named lvdt_driver or lvdt_<side>)
        return [s for s in self.statuses
                if s.name in ('lvdt_driver: sensor', f'lvdt_{self.side}: sensor')]

    def status_where(self, pred: Callable[[DiagnosticStatus], bool]) -> DiagnosticStatus | None:
        return next((s for s in reversed(self.mine()) if pred(s)), None)


def values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def send(executor: Any, probe: Probe, driver: LvdtDriverNode, volts: float, t_ns: int) -> None:
    """Publish one raw sample and spin until the driver has taken it."""
    before = driver.checker.received
    msg = Vector3Stamped()
    msg.header.stamp = ns_to_stamp(t_ns)
    msg.header.frame_id = 'lvdt_left'
    msg.vector.x = volts
    probe.raw.publish(msg)
    assert spin_until(executor, lambda: driver.checker.received > before, 2.0), \
        'the driver did not receive a sample'


def settle(executor: Any, seconds: float) -> None:
    """Spin for a while so anything in flight arrives."""
    spin_until(executor, lambda: False, seconds)


# --- topic backend -------------------------------------------------------------------------
def test_topic_backend_publishes_good_samples_and_drops_bad_ones(ros_context: Any,
                                                                 executor: Any) -> None:
    n = 3
    driver = start_driver(ros_context, executor, {
        'side': 'left', 'recovery_samples': n, 'dropout_timeout_s': 5.0})
    probe = Probe(ros_context, executor, 'left')
    assert spin_until(executor, lambda: probe.connected(driver) and
                      probe.raw.get_subscription_count() > 0, 5.0)
    k = 0

    def good(count: int) -> list[tuple[int, float]]:
        nonlocal k
        sent = []
        for _ in range(count):
            v = 1.0 + 0.013 * k          # moving: never stuck; 0.13 mm steps: never a spike
            send(executor, probe, driver, v, T0_NS + k * PERIOD_NS)
            sent.append((T0_NS + k * PERIOD_NS, v))
            k += 1
        return sent

    def bad(volts: float) -> int:
        nonlocal k
        t = T0_NS + k * PERIOD_NS
        send(executor, probe, driver, volts, t)
        k += 1
        return t

    sent = good(n + 10)
    assert spin_until(executor, lambda: len(probe.points) >= 10, 3.0)
    settle(executor, 0.1)
    assert len(probe.points) == 10       # the first n were withheld (startup)
    for (t, v), msg in zip(sent[n:], probe.points):
        assert stamp_to_ns(msg.header.stamp) == t
        assert msg.header.frame_id == 'lvdt_left'
        assert msg.point.z == pytest.approx(v / 100.0, abs=1e-12)
        assert msg.point.x == 0.0 and msg.point.y == 0.0
    assert spin_until(executor, lambda: probe.status_where(
        lambda s: s.level == DiagnosticStatus.OK and s.message == 'ok') is not None, 3.0)

    bad_stamps = []
    for volts, fault, level in ((float('nan'), 'nan', DiagnosticStatus.ERROR),
                                (10.5, 'out_of_stroke', DiagnosticStatus.ERROR),
                                (1.0 + 0.013 * k + 2.0, 'spike', DiagnosticStatus.WARN)):
        t_before = driver.get_clock().now().nanoseconds
        bad_stamps.append(bad(volts))      # returns once the driver has taken the sample
        t_after = driver.get_clock().now().nanoseconds

        def first_report(f: str = fault, t0: int = t_before) -> tuple[int, Any] | None:
            return next(((t, s) for t, s in probe.stamped if t >= t0 and s.name ==
                         'lvdt_driver: sensor' and s.message.startswith(f)), None)
        assert spin_until(executor, lambda: first_report() is not None, 1.0), fault
        stamp, status = first_report()
        # Reported at once, from the sample's own callback (stamped while the driver took
        # it), not at the next 1 Hz tick: a tick would have to fall in those few ms.
        assert t_before <= stamp <= t_after, (fault, (stamp - t_before) / 1e6)
        assert status.level == level
        assert values(status)[f'faults_{fault}'] == '1'
        sent += good(n + 2)
    assert spin_until(executor, lambda: len(probe.points) == 10 + 3 * 2, 3.0)
    settle(executor, 0.1)
    assert len(probe.points) == 16
    published = {stamp_to_ns(m.header.stamp): m.point.z for m in probe.points}
    assert not set(bad_stamps) & set(published)
    assert all(math.isfinite(z) and abs(z) <= 0.1 for z in published.values())
    truth = dict(sent)
    assert all(z == pytest.approx(truth[t] / 100.0, abs=1e-12) for t, z in published.items())
    assert driver.checker.counts['nan'] == 1 and driver.checker.counts['spike'] == 1


def test_topic_backend_reports_a_dropout(ros_context: Any, executor: Any) -> None:
    driver = start_driver(ros_context, executor, {'side': 'left', 'dropout_timeout_s': 0.3,
                                                  'recovery_samples': 1})
    probe = Probe(ros_context, executor, 'left')
    assert spin_until(executor, lambda: probe.connected(driver) and
                      probe.raw.get_subscription_count() > 0, 5.0)
    now = driver.get_clock().now().nanoseconds
    for i in range(3):
        send(executor, probe, driver, 0.5 + 0.01 * i, now + i * PERIOD_NS)
    start = time.monotonic()
    assert spin_until(executor, lambda: probe.status_where(
        lambda s: s.message.startswith('dropout')) is not None, 2.0)
    assert time.monotonic() - start >= 0.25
    status = probe.status_where(lambda s: s.message.startswith('dropout'))
    assert status is not None and status.level == DiagnosticStatus.ERROR
    assert values(status)['faults_dropout'] == '1'


# --- serial backend ------------------------------------------------------------------------
def test_serial_backend_on_a_pseudo_terminal(ros_context: Any, executor: Any) -> None:
    master, slave = os.openpty()
    try:
        # Named lvdt_right and no side given: the side comes from the name.
        driver = start_driver(ros_context, executor, {
            'backend': 'serial', 'serial.port': os.ttyname(slave), 'recovery_samples': 2,
            'dropout_timeout_s': 1.0}, name='lvdt_right')
        assert driver.side == 'right'
        probe = Probe(ros_context, executor, 'right')
        assert spin_until(executor, lambda: probe.connected(driver), 5.0)
        os.write(master, b'\n')        # the line end the reader syncs on
        volts = [0.25 + 0.05 * i for i in range(8)]
        t_start = driver.get_clock().now().nanoseconds
        for i, v in enumerate(volts):
            before = driver.checker.received
            line = f'{v:.4f}\n'.encode()
            if i == 3:                 # a line in two pieces
                os.write(master, line[:3])
                settle(executor, 0.05)
                line = line[3:]
            os.write(master, line)
            assert spin_until(executor, lambda: driver.checker.received > before, 2.0)
        assert spin_until(executor, lambda: len(probe.points) >= len(volts) - 2, 2.0)
        zs = [m.point.z for m in probe.points]
        assert zs == pytest.approx([v / 100.0 for v in volts[2:]], abs=1e-9)
        stamps = [stamp_to_ns(m.header.stamp) for m in probe.points]
        assert stamps == sorted(stamps) and stamps[0] > t_start
        assert all(m.header.frame_id == 'lvdt_right' for m in probe.points)

        # Garbage is counted and dropped; the node carries on.
        os.write(master, b'hello\n\xff\xfe\x00\n1.0;2.0\n')
        os.write(master, b'0.6500\n')
        assert spin_until(executor, lambda: len(probe.points) == len(volts) - 2 + 1, 2.0)
        assert probe.points[-1].point.z == pytest.approx(0.0065, abs=1e-9)
        assert spin_until(executor, lambda: probe.status_where(
            lambda s: values(s).get('serial_garbage_lines') == '3') is not None, 2.5)
        # Then silence: a dropout.
        assert spin_until(executor, lambda: probe.status_where(
            lambda s: s.message.startswith('dropout')) is not None, 3.0)
    finally:
        os.close(master)
        os.close(slave)


# --- iio backend ---------------------------------------------------------------------------
def test_iio_backend_against_a_fake_sysfs_tree(ros_context: Any, executor: Any,
                                               tmp_path: Path) -> None:
    dev = tmp_path / 'iio:device0'
    dev.mkdir()
    (dev / 'in_voltage_scale').write_text('0.3125\n')      # mV per count
    (dev / 'in_voltage1_offset').write_text('-16\n')
    raw = dev / 'in_voltage1_raw'

    def write_raw(counts: int) -> None:
        tmp = dev / '.raw.tmp'
        tmp.write_text(f'{counts}\n')
        os.replace(tmp, raw)   # atomic: the node never reads a half-written file

    def volts(counts: int) -> float:
        return (counts - 16) * 0.3125e-3

    write_raw(16000)
    driver = start_driver(ros_context, executor, {
        'side': 'left', 'backend': 'iio', 'iio.device_dir': str(dev), 'iio.channel': 1,
        'sample_rate_hz': 100.0, 'recovery_samples': 2})
    probe = Probe(ros_context, executor, 'left')
    assert spin_until(executor, lambda: probe.connected(driver), 5.0)
    written = set()
    deadline = time.monotonic() + 5.0
    i = 0
    while len(probe.points) < 20 and time.monotonic() < deadline:
        counts = 16000 + 7 * (i % 13)        # 2.2 mV steps: moving, never a spike
        written.add(counts)
        write_raw(counts)
        executor.spin_once(timeout_sec=0.005)
        i += 1
    assert len(probe.points) >= 20
    allowed = [volts(c) / 100.0 for c in written]
    for m in probe.points:
        assert min(abs(m.point.z - z) for z in allowed) < 1e-12
        assert m.header.frame_id == 'lvdt_left'
    stamps = [stamp_to_ns(m.header.stamp) for m in probe.points]
    assert stamps == sorted(stamps)

    # A constant reading: the ADC or its cable is stuck.
    n_before = len(probe.points)
    assert spin_until(executor, lambda: probe.status_where(
        lambda s: s.message.startswith('stuck')) is not None, 3.0)
    status = probe.status_where(lambda s: s.message.startswith('stuck'))
    assert status is not None and status.level == DiagnosticStatus.ERROR
    assert len(probe.points) - n_before <= 60   # at most stuck_time_s of readings at 100 Hz

    # An unreadable file gives no readings: counted, then a dropout.
    raw.write_text('garbage\n')
    assert spin_until(executor, lambda: probe.status_where(
        lambda s: s.message.startswith('dropout')) is not None, 3.0)
    status = probe.status_where(lambda s: s.message.startswith('dropout'))
    assert status is not None and int(values(status)['iio_read_errors']) > 0


# --- parameters ----------------------------------------------------------------------------
def test_invalid_parameter_changes_are_refused_with_a_reason(ros_context: Any,
                                                             executor: Any) -> None:
    driver = start_driver(ros_context, executor, {'side': 'left'})
    before = driver.binding.value
    for name, value, why in (
            ('stroke_m', -0.1, 'stroke_m'),                      # a bound
            ('stroke_m', 0.0, 'stroke_m'),                       # an open bound
            ('stuck_tolerance_m', 0.02, 'spike_threshold_m'),    # a cross-check
            ('calibration.gain_m_per_v', 0.0, 'gain'),
            ('calibration.model', 'cubic', 'calibration.model'),
            ('backend', 'iio', 'read-only'),                     # start-only: read-only
            ('side', 'right', 'read-only'),
            ('stuck_time_s', 1, 'type')):                        # an int for a double
        result = driver.set_parameters([Parameter(name, value=value)])[0]
        assert result.successful is False, name
        assert why in result.reason, (name, result.reason)
        assert driver.binding.value == before
        assert driver.checker.params == before
    result = driver.set_parameters([Parameter('spike_threshold_m', value=0.02)])[0]
    assert result.successful is True
    assert driver.binding.value.spike_threshold_m == 0.02
    assert driver.checker.params.spike_threshold_m == 0.02
    assert driver.get_parameter('spike_threshold_m').value == 0.02


def test_bad_startup_configurations_are_refused(ros_context: Any, executor: Any,
                                                tmp_path: Path) -> None:
    cases: list[tuple[dict[str, Any], str | None, str]] = [
        ({'side': 'right'}, 'lvdt_left', 'contradicts'),
        ({}, None, 'does not say'),
        ({'side': 'left', 'backend': 'iio', 'iio.device_dir': str(tmp_path / 'x')}, None,
         'iio.device_dir'),
        ({'side': 'left', 'backend': 'serial', 'serial.port': str(tmp_path / 'tty')}, None,
         'serial.port'),
        ({'side': 'left', 'stuck_tolerance_m': 0.05}, None, 'stuck_tolerance_m'),
    ]
    for params, name, why in cases:
        with pytest.raises(ConfigError, match=why):
            start_driver(ros_context, executor, params, name=name)


def test_main_exits_2_with_one_line_on_a_bad_config(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / 'lvdt_driver'
    cmd = [str(exe)] if exe.exists() else [sys.executable, '-m', 'his_control.ros.lvdt_driver']
    env = dict(os.environ, ROS_DOMAIN_ID='99')
    for args in (['-p', 'side:=left', '-p', 'stroke_m:=5.0'],
                 ['-p', 'side:=left', '-p', 'stroke_m:=1'],
                 ['-r', '__node:=lvdt_left', '-p', 'side:=right']):
        proc = subprocess.run(cmd + ['--ros-args'] + args, capture_output=True, text=True,
                              timeout=20, env=env)
        assert proc.returncode == 2, (args, proc.stdout, proc.stderr)
        lines = proc.stdout.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('lvdt_driver: '), proc.stdout
        assert 'Traceback' not in proc.stderr


# --- with the simulated rig ----------------------------------------------------------------
def test_with_the_simulated_rig(ros_context: Any, executor: Any) -> None:
    rig = SimRigNode(context=ros_context)
    executor.add_node(rig)
    left = start_driver(ros_context, executor, {}, name='lvdt_left')
    right = start_driver(ros_context, executor, {}, name='lvdt_right')
    probe = Node('probe', context=ros_context)
    executor.add_node(probe)
    points: dict[str, dict[int, float]] = {'left': {}, 'right': {}}
    truth: dict[int, tuple[float, float]] = {}
    # Deep queues: the rig publishes from its own thread, whatever the test's executor does.
    for side in points:
        probe.create_subscription(
            PointStamped, f'lvdt/{side}/displacement',
            lambda m, s=side: points[s].__setitem__(stamp_to_ns(m.header.stamp), m.point.z),
            QoSProfile(depth=1000, reliability=SENSOR_QOS.reliability))
    probe.create_subscription(JointState, 'sim/truth', lambda m: truth.__setitem__(
        stamp_to_ns(m.header.stamp), (m.position[4], m.position[5])),
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))

    def matched(side: str) -> int:
        return sum(1 for t in points[side] if t in truth)
    assert spin_until(executor, lambda: min(matched(s) for s in points) >= 150, 20.0), \
        {s: matched(s) for s in points}
    for i, side in enumerate(('left', 'right')):
        errors = [z - truth[t][i] for t, z in points[side].items() if t in truth]
        assert len(errors) >= 150
        rms = math.sqrt(sum(e * e for e in errors) / len(errors))
        assert 0.5e-4 < rms < 2e-4          # the sim's 0.1 mm noise, nothing more
    for node in (left, right):
        assert {f: n for f, n in node.checker.counts.items() if f != 'dropout' and n} == {}


# --- the zero service ----------------------------------------------------------------------
def _call(executor: Any, client: Any, request: Any) -> Any:
    assert spin_until(executor, client.service_is_ready, 5.0), client.srv_name
    future = client.call_async(request)
    assert spin_until(executor, future.done, 5.0), client.srv_name
    return future.result()


def _param_over_ros(executor: Any, probe: Probe, name: str) -> float:
    """What ``ros2 param get /lvdt_left NAME`` shows (the node's get_parameters service)."""
    from rcl_interfaces.srv import GetParameters
    client = probe.node.create_client(GetParameters, '/lvdt_left/get_parameters')
    reply = _call(executor, client, GetParameters.Request(names=[name]))
    return float(reply.values[0].double_value)


def test_zero_service_makes_the_current_position_read_zero(ros_context: Any,
                                                           executor: Any) -> None:
    from std_srvs.srv import Trigger
    n = 20
    driver = start_driver(ros_context, executor, {
        'recovery_samples': 2, 'dropout_timeout_s': 5.0, 'zero_samples': n, 'stroke_m': 0.05,
        'zero_max_spread_m': 1e-3, 'calibration.offset_v': 0.1}, name='lvdt_left')
    probe = Probe(ros_context, executor, 'left')
    zero = probe.node.create_client(Trigger, '/lvdt_left/zero')
    assert spin_until(executor, lambda: probe.connected(driver) and
                      probe.raw.get_subscription_count() > 0, 5.0)
    k = 0

    def feed(count: int, volts: Callable[[int], float]) -> None:
        nonlocal k
        for _ in range(count):
            send(executor, probe, driver, volts(k), T0_NS + k * PERIOD_NS)
            k += 1

    def at_rest(i: int) -> float:
        return 2.0 + 0.002 * (i % 3)     # 2.002 V mean-ish, 0.02 mm of noise

    # Too few readings yet: refused, with how long to wait.
    feed(10, at_rest)
    reply = _call(executor, zero, Trigger.Request())
    assert not reply.success and 'only 8 of 20 sane readings' in reply.message, reply.message
    assert driver.binding.value.calibration.offset_v == 0.1

    feed(n, at_rest)
    expected = sum(at_rest(i) for i in range(k - n, k)) / n
    reply = _call(executor, zero, Trigger.Request())
    assert reply.success, reply.message
    assert 'calibration.offset_v 0.1 ->' in reply.message
    assert driver.binding.value.calibration.offset_v == pytest.approx(expected, abs=1e-12)
    shown = driver.get_parameter('calibration.offset_v').value
    assert shown == pytest.approx(expected, abs=1e-12)
    assert _param_over_ros(executor, probe, 'calibration.offset_v') == \
        pytest.approx(expected, abs=1e-12)
    # The same position now reads ~0 (after the recovery a parameter change restarts).
    before = len(probe.points)
    feed(12, at_rest)
    assert spin_until(executor, lambda: len(probe.points) >= before + 10, 3.0)
    zs = [m.point.z for m in probe.points[before:]]
    assert max(abs(z) for z in zs) < 3e-5           # the 0.02 mm pattern around 0
    assert abs(sum(zs) / len(zs)) < 1e-5

    # Moving: 0.3 mm a reading over 1.8 mm, no spike, but no zero either.
    offset = driver.binding.value.calibration.offset_v
    feed(n + 2, lambda i: 2.0 + 0.03 * (i % 7))
    reply = _call(executor, zero, Trigger.Request())
    assert not reply.success and 'not steady' in reply.message, reply.message
    assert driver.binding.value.calibration.offset_v == offset

    # In a fault: refused; after it the window fills again from scratch.
    feed(1, lambda i: float('nan'))
    reply = _call(executor, zero, Trigger.Request())
    assert not reply.success and 'in fault (nan)' in reply.message, reply.message
    feed(2 + 5, at_rest)
    reply = _call(executor, zero, Trigger.Request())
    assert not reply.success and 'only 5 of 20' in reply.message, reply.message
    assert driver.binding.value.calibration.offset_v == offset


def test_zero_with_a_polynomial_shifts_its_constant_term(ros_context: Any,
                                                         executor: Any) -> None:
    from std_srvs.srv import Trigger
    driver = start_driver(ros_context, executor, {
        'recovery_samples': 1, 'dropout_timeout_s': 5.0, 'zero_samples': 5,
        'calibration.model': 'polynomial',
        'calibration.polynomial_v_to_m': [1e-5, 0.01, 0.0]}, name='lvdt_left')
    probe = Probe(ros_context, executor, 'left')
    zero = probe.node.create_client(Trigger, '/lvdt_left/zero')
    assert spin_until(executor, lambda: probe.raw.get_subscription_count() > 0, 5.0)
    volts = [1.0 + 0.001 * (i % 2) for i in range(8)]
    for i, v in enumerate(volts):
        send(executor, probe, driver, v, T0_NS + i * PERIOD_NS)
    # Shifted by -10 mm, +0.1 m of stroke would need more than the ADC's 10.5 V: refused
    # through the parameter's own validation, nothing changed.
    reply = _call(executor, zero, Trigger.Request())
    assert not reply.success and 'not accepted: stroke_m=0.1' in reply.message, reply.message
    assert driver.binding.value.calibration.polynomial_v_to_m == [1e-5, 0.01, 0.0]
    assert driver.set_parameters([Parameter('stroke_m', value=0.05)])[0].successful
    for i, v in enumerate(volts):
        send(executor, probe, driver, v, T0_NS + (10 + i) * PERIOD_NS)
    reply = _call(executor, zero, Trigger.Request())
    assert reply.success, reply.message
    mean = sum(1e-5 * v * v + 0.01 * v for v in volts[-5:]) / 5
    coeffs = driver.binding.value.calibration.polynomial_v_to_m
    assert coeffs[:2] == [1e-5, 0.01] and coeffs[2] == pytest.approx(-mean, abs=1e-15)
    assert list(driver.get_parameter('calibration.polynomial_v_to_m').value) == coeffs
