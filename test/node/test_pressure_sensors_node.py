"""pressure_sensors with real rclpy against a simulated IIO folder (SimIioDevice): values and
units, every fault on /diagnostics, and never a wrong or faulted value published."""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable

import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402
from sensor_msgs.msg import FluidPressure  # noqa: E402

from his_control.core.errors import ConfigError  # noqa: E402
from his_control.core.units import NS  # noqa: E402
from his_control.ros.msgs import CLOCK_QOS, STATE_QOS, ns_to_stamp, stamp_to_ns  # noqa: E402
from his_control.ros.pressure_sensors import PressureSensorsNode  # noqa: E402
from his_control.sim.iio_device import (PRESSURE_1, PRESSURE_2, SimIioDevice,  # noqa: E402
                                        rig_device)

DEEP = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
CHANNELS = {'p1': PRESSURE_1, 'p2': PRESSURE_2}


class Probe:
    """Records both pressure topics and the node's diagnostics."""

    def __init__(self, ctx: Any, executor: Any) -> None:
        self.node = rclpy.create_node('probe', context=ctx)
        executor.add_node(self.node)
        self.msgs: dict[str, list[FluidPressure]] = {'p1': [], 'p2': []}
        for name, out in self.msgs.items():
            self.node.create_subscription(FluidPressure, f'his/pressure/{name}', out.append,
                                          DEEP)
        self.statuses: list[DiagnosticStatus] = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      lambda m: self.statuses.extend(m.status), STATE_QOS)

    def status(self, name: str, pred: Callable[[DiagnosticStatus], bool],
               since: int = 0) -> DiagnosticStatus | None:
        """The newest status of ``name`` that ``pred`` holds for, among those received
        after the first ``since``."""
        return next((s for s in reversed(self.statuses[since:])
                     if s.name == f'pressure_sensors: {name}' and pred(s)), None)


def values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


class Rig:
    """The test's side of the ADC: both transducers kept moving (never stuck) by small
    steps, each written value remembered (quantised, in Pa)."""

    def __init__(self, dev: SimIioDevice) -> None:
        self.dev = dev
        self.base = {'p1': 2.0, 'p2': 1.5}       # V: 200 kPa and 150 kPa
        self.moving = {'p1': True, 'p2': True}
        self.written: dict[str, set[float]] = {'p1': set(), 'p2': set()}
        self.i = 0

    def step(self) -> None:
        self.i += 1
        for name, k in CHANNELS.items():
            if self.moving[name]:
                v = self.base[name] + 0.002 * (self.i % 7)     # 200 Pa steps
                self.written[name].add(self.dev.set_input_volts(k, v) * 1e5)


def spin_rig(executor: Any, rig: Rig, predicate: Callable[[], bool],
             timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        rig.step()
        executor.spin_once(timeout_sec=0.005)
    return predicate()


def start(ctx: Any, executor: Any, dev: SimIioDevice, **params: Any) -> PressureSensorsNode:
    overrides = {'iio.device_dir': str(dev.dir), 'sample_rate_hz': 100.0,
                 'recovery_samples': 2, 'stuck_time_s': 0.5, **params}
    node = PressureSensorsNode(context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()])
    executor.add_node(node)
    return node


def test_values_units_and_every_fault(ros_context: Any, executor: Any, tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    rig = Rig(dev)
    rig.step()
    node = start(ros_context, executor, dev)
    probe = Probe(ros_context, executor)
    assert spin_rig(executor, rig, lambda: all(len(m) >= 10 for m in probe.msgs.values()))
    for name, frame in (('p1', 'his_circuit_p1'), ('p2', 'his_circuit_p2')):
        msgs = probe.msgs[name]
        assert all(m.header.frame_id == frame for m in msgs)
        assert all(m.variance == pytest.approx(1000.0 ** 2) for m in msgs)   # noise_std_pa^2
        # Pa: 1e5 Pa per volt of what the ADC reads (its 0.3125 mV codes: 31.25 Pa).
        low = rig.base[name] * 1e5
        assert all(low - 40.0 <= m.fluid_pressure <= low + 1240.0 for m in msgs), name
        assert all(min(abs(m.fluid_pressure - w) for w in rig.written[name]) < 1e-6
                   for m in msgs)
        stamps = [stamp_to_ns(m.header.stamp) for m in msgs]
        assert stamps == sorted(stamps) and stamps[0] > 0
        # The grid's instants (GridSampler), each once: the LVDT drivers' instants.
        period = int(1e9 / 100.0)                          # its sample_rate_hz
        assert all(s % period == 0 for s in stamps) and len(set(stamps)) == len(stamps)
    assert spin_rig(executor, rig, lambda: probe.status(
        'p1', lambda s: s.level == DiagnosticStatus.OK and s.message == 'ok') is not None)

    def fault(name: str, expect: str, inject: Callable[[], None],
              heal: Callable[[], None]) -> None:
        """Inject, see ERROR naming it and nothing published on that channel, heal, see the
        channel publish again; the other channel publishes throughout."""
        other = 'p2' if name == 'p1' else 'p1'
        since = len(probe.statuses)
        inject()
        assert spin_rig(executor, rig, lambda: probe.status(
            name, lambda s: s.message.startswith(expect), since) is not None), expect
        status = probe.status(name, lambda s: s.message.startswith(expect), since)
        assert status is not None and status.level == DiagnosticStatus.ERROR, status
        assert int(values(status)[f'faults_{expect}']) >= 1
        assert node.channels[name].checker.fault == expect
        n, n_other = len(probe.msgs[name]), len(probe.msgs[other])
        t_fault = node.get_clock().now().nanoseconds
        assert spin_rig(executor, rig, lambda: len(probe.msgs[other]) >= n_other + 10)
        # Nothing while the fault lasts (a message stamped before it may still arrive).
        assert all(stamp_to_ns(m.header.stamp) < t_fault for m in probe.msgs[name][n:])
        heal()
        assert spin_rig(executor, rig, lambda: node.channels[name].checker.state == 'ok')
        assert spin_rig(executor, rig, lambda: any(
            stamp_to_ns(m.header.stamp) > t_fault for m in probe.msgs[name]))

    raw1 = dev.input_file(PRESSURE_1)
    fault('p1', 'unreadable', lambda: dev.inject(raw1, 'missing'), lambda: dev.heal(raw1))
    status = probe.status('p1', lambda s: s.message.startswith('unreadable'))
    assert status is not None and 'in_voltage2_raw' in status.message      # names the file
    fault('p1', 'unreadable', lambda: dev.inject(raw1, 'garbage'), lambda: dev.heal(raw1))

    def set_base(name: str, volts: float) -> Callable[[], None]:
        return lambda: rig.base.__setitem__(name, volts)
    fault('p2', 'above_range', set_base('p2', 10.1), set_base('p2', 1.5))   # 1.01 MPa
    fault('p2', 'below_range', set_base('p2', -0.2), set_base('p2', 1.5))   # -20 kPa
    fault('p1', 'above_range', set_base('p1', 10.3), set_base('p1', 2.0))   # beyond the ADC

    # Stuck: one value for longer than stuck_time_s (0.5 s).
    t0 = time.monotonic()
    fault('p1', 'stuck', lambda: rig.moving.__setitem__('p1', False),
          lambda: rig.moving.__setitem__('p1', True))
    assert time.monotonic() - t0 >= 0.5

    # Never a wrong output: every value published is one the ADC held, in range.
    for name in CHANNELS:
        assert all(min(abs(m.fluid_pressure - w) for w in rig.written[name]) < 1e-6
                   and -1e4 <= m.fluid_pressure <= 1e6 and math.isfinite(m.fluid_pressure)
                   for m in probe.msgs[name]), name
    counts = node.channels['p1'].checker.counts
    assert counts['unreadable'] >= 2 and counts['above_range'] >= 1 and counts['stuck'] >= 1
    assert node.channels['p2'].checker.counts['below_range'] >= 1


def test_no_device_at_start_is_reported_and_found_later(ros_context: Any, executor: Any,
                                                        tmp_path: Path) -> None:
    """The folder appears after the node started (a rig brought up later): the node lives,
    says what is missing, and publishes once the channels are there."""
    folder = tmp_path / 'later'
    node = PressureSensorsNode(context=ros_context, parameter_overrides=[
        Parameter('iio.device_dir', value=str(folder / 'iio:device0')),
        Parameter('recovery_samples', value=1)])
    executor.add_node(node)
    probe = Probe(ros_context, executor)
    assert spin_until(executor, lambda: probe.status(
        'p2', lambda s: s.level == DiagnosticStatus.ERROR and 'no such folder' in s.message)
        is not None, 10.0)
    assert probe.msgs['p1'] == [] and probe.msgs['p2'] == []
    rig = Rig(rig_device(folder))
    assert spin_rig(executor, rig, lambda: all(len(m) >= 3 for m in probe.msgs.values()))


def test_samples_on_sim_time(ros_context: Any, executor: Any, tmp_path: Path) -> None:
    """With use_sim_time the timer runs on /clock and the readings carry its stamps."""
    dev = rig_device(tmp_path)
    rig = Rig(dev)
    rig.step()
    node = start(ros_context, executor, dev, use_sim_time=True, recovery_samples=1)
    probe = Probe(ros_context, executor)
    clock = probe.node.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
    assert spin_until(executor, lambda: node.count_subscribers('/clock') > 0, 10.0)
    spin_until(executor, lambda: False, 0.3)
    assert probe.msgs['p1'] == []                      # no clock yet: no sample
    t = 1000 * NS
    for _ in range(2000):
        t += NS // 100
        clock.publish(ClockMsg(clock=ns_to_stamp(t)))
        rig.step()
        executor.spin_once(timeout_sec=0.005)
        if len(probe.msgs['p1']) >= 5:
            break
    assert len(probe.msgs['p1']) >= 5
    assert all(1000 * NS < stamp_to_ns(m.header.stamp) <= t for m in probe.msgs['p1'])


def test_bad_configurations_are_refused(ros_context: Any, tmp_path: Path) -> None:
    for params, why in (({'min_pa': 2e6}, 'min_pa'),
                        ({'p1.pa_per_v': 0.0}, 'non-zero'),
                        ({'p2.channel': 2}, 'one transducer per channel'),
                        ({'p1.pa_per_v': 1e4}, 'full_scale_v'),      # 1 MPa needs 100 V
                        ({'stuck_tolerance_pa': 6e4}, 'spike_threshold_pa')):
        with pytest.raises(ConfigError, match=why):
            PressureSensorsNode(context=ros_context, parameter_overrides=[
                Parameter(k, value=v) for k, v in params.items()])


def test_run_time_changes(ros_context: Any, executor: Any, tmp_path: Path) -> None:
    node = start(ros_context, executor, rig_device(tmp_path))
    result = node.set_parameters([Parameter('max_pa', value=5e5)])[0]
    assert result.successful
    assert node.channels['p1'].checker.limits.hi == 5e5
    for name, value, why in (('sample_rate_hz', 50.0, 'read-only'),
                             ('p1.channel', 5, 'read-only'),
                             ('min_pa', 6e5, 'min_pa')):
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and why in result.reason, (name, result.reason)
