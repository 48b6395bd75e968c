"""roll_actuator with real rclpy against a simulated IIO folder (SimIioDevice), and with
sim_rig in devices mode: volts and N*m, limits, refusals, e-stop, lifecycle, the load cell."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from his_control.core.units import NS  # noqa: E402
from his_control.ros.msgs import STATE_QOS, ns_to_stamp, stamp_to_ns  # noqa: E402
from his_control.ros.roll_actuator import RollActuatorNode  # noqa: E402
from his_control.sim.iio_device import (LOAD_CELL, ROLL_ACTUATOR, SimIioDevice,  # noqa: E402
                                        rig_device)

DEEP = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
#: One code of the simulated bipolar 16-bit DAC (V), and of the ADC (V).
DAC_LSB = 20.0 / 65536.0
ADC_LSB = 0.3125e-3
SUCCESS = TransitionCallbackReturn.SUCCESS


def start(ctx: Any, executor: Any, device_dir: Path, **params: Any) -> RollActuatorNode:
    overrides = {'dac.device_dir': str(device_dir), 'load_cell.device_dir': str(device_dir),
                 'command_timeout_s': 0.5, 'stop_ramp_s': 0.0, 'load_cell.sample_rate_hz':
                 100.0, **params}
    node = RollActuatorNode(context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()])
    executor.add_node(node)
    return node


class Probe:
    """Sends moments and e-stops, calls the services, records what comes back."""

    def __init__(self, ctx: Any, executor: Any) -> None:
        self.node = rclpy.create_node('probe', context=ctx)
        self.executor = executor
        executor.add_node(self.node)
        self.moment = self.node.create_publisher(WrenchStamped, 'disturbance/roll_moment',
                                                 STATE_QOS)
        self.estop = self.node.create_publisher(Bool, 'actuator/estop', STATE_QOS)
        self.measured: list[JointState] = []
        self.node.create_subscription(JointState, 'disturbance/measured', self.measured.append,
                                      DEEP)
        self.statuses: list[DiagnosticStatus] = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      lambda m: self.statuses.extend(m.status), STATE_QOS)

    def connected(self, node: RollActuatorNode) -> bool:
        return self.moment.get_subscription_count() > 0 and \
            self.estop.get_subscription_count() > 0 and \
            node.pub_measured.get_subscription_count() > 0

    def send(self, moment: float, stamp_ns: int | None = None, frame: str = 'roll_actuator',
             force_x: float = 0.0) -> None:
        msg = WrenchStamped()
        msg.header.stamp = ns_to_stamp(time.time_ns() if stamp_ns is None else stamp_ns)
        msg.header.frame_id = frame
        msg.wrench.torque.x = moment
        msg.wrench.force.x = force_x
        self.moment.publish(msg)

    def call(self, service: str) -> Trigger.Response:
        client = self.node.create_client(Trigger, service)
        assert spin_until(self.executor, client.service_is_ready, 10.0), service
        future = client.call_async(Trigger.Request())
        assert spin_until(self.executor, future.done, 10.0), service
        return future.result()

    def status(self, name: str, pred: Callable[[DiagnosticStatus], bool],
               since: int = 0) -> DiagnosticStatus | None:
        return next((s for s in reversed(self.statuses[since:])
                     if s.name == f'roll_actuator: {name}' and pred(s)), None)


def volts(dev: SimIioDevice) -> float | None:
    return dev.output_volts(ROLL_ACTUATOR)


def near(dev: SimIioDevice, v: float) -> Callable[[], bool]:
    return lambda: (out := volts(dev)) is not None and abs(out - v) <= DAC_LSB


def values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_the_command_path(ros_context: Any, executor: Any, tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    dev.set_input_volts(LOAD_CELL, 0.0)
    node = start(ros_context, executor, dev.dir)
    probe = Probe(ros_context, executor)
    assert spin_until(executor, lambda: probe.connected(node), 10.0)
    # Unconfigured and inactive: commands are not written.
    probe.send(20.0)
    spin_until(executor, lambda: node.guard.accepted > 0, 5.0)
    assert near(dev, 0.0)()
    assert node.trigger_configure() == SUCCESS
    probe.send(20.0)
    spin_until(executor, lambda: node.guard.accepted > 1, 5.0)
    assert near(dev, 0.0)() and node.writes == 1          # the zero of configure
    assert node.trigger_activate() == SUCCESS

    # 25 N*m at 100 N*m/V: 0.25 V on the DAC.
    probe.send(25.0)
    assert spin_until(executor, near(dev, 0.25), 5.0), volts(dev)
    assert node.last.reason == 'ok'

    # No fresh command for command_timeout_s (0.5 s): 0 V.
    t0 = time.monotonic()
    assert spin_until(executor, near(dev, 0.0), 10.0)
    assert time.monotonic() - t0 >= 0.4 and node.last.reason == 'timeout'
    assert spin_until(executor, lambda: probe.status('actuator', lambda s: s.level ==
                      DiagnosticStatus.WARN and 'no fresh' in s.message) is not None, 5.0)

    # Beyond max_moment_nm (100): clamped and counted.
    probe.send(250.0)
    assert spin_until(executor, near(dev, 1.0), 5.0), volts(dev)
    assert node.guard.clamps == 1 and node.last.reason == 'clamped'
    probe.send(-250.0)
    assert spin_until(executor, near(dev, -1.0), 5.0)
    assert node.guard.clamps == 2

    # Malformed and badly stamped commands: refused, counted, never written.
    probe.send(40.0)
    assert spin_until(executor, near(dev, 0.4), 5.0)
    refused_before = node._refusals.malformed + node._refusals.refused
    now = node.get_clock().now().nanoseconds
    for kwargs in ({'moment': float('nan')}, {'moment': 60.0, 'force_x': float('inf')},
                   {'moment': 60.0, 'frame': 'base_link'},
                   {'moment': 60.0, 'stamp_ns': now + 10 * NS},      # 10 s ahead
                   {'moment': 60.0, 'stamp_ns': now - 5 * NS}):      # stale
        probe.send(**kwargs)
    assert spin_until(executor, lambda: node._refusals.malformed + node._refusals.refused
                      >= refused_before + 5, 5.0)
    assert node._refusals.malformed == 3 and node.guard.gate.counts['future'] == 1
    assert node.guard.gate.counts['stale'] == 1
    assert node.guard.gate.value == 40.0                   # none of them taken
    assert volts(dev) in (pytest.approx(0.4, abs=DAC_LSB), pytest.approx(0.0, abs=DAC_LSB))
    assert spin_until(executor, lambda: (s := probe.status('actuator', lambda s: True))
                      is not None and values(s)['refused_future'] == '1', 5.0)

    # E-stop on the topic: 0 V at once, latched; commands do not move it.
    probe.estop.publish(Bool(data=True))
    assert spin_until(executor, near(dev, 0.0), 5.0)
    accepted = node.guard.accepted
    probe.send(30.0)
    assert spin_until(executor, lambda: node.guard.accepted > accepted, 5.0)
    spin_until(executor, lambda: False, 0.05)
    assert near(dev, 0.0)() and node.guard.estop_latched
    response = probe.call('/roll_actuator/reset_estop')
    assert not response.success and 'still asserted' in response.message
    probe.estop.publish(Bool(data=False))
    assert spin_until(executor, lambda: not node.guard.estop_input, 5.0)
    assert node.guard.estop_latched
    assert probe.call('/roll_actuator/reset_estop').success
    probe.send(30.0)
    assert spin_until(executor, near(dev, 0.3), 5.0)
    # ... and by the service.
    assert probe.call('/roll_actuator/estop').success
    assert near(dev, 0.0)() and node.guard.estop_reason == '~/estop'
    assert probe.call('/roll_actuator/reset_estop').success

    # Deactivate: 0 V, and commands are no longer written.
    probe.send(30.0)
    assert spin_until(executor, near(dev, 0.3), 5.0)
    assert node.trigger_deactivate() == SUCCESS
    assert near(dev, 0.0)()
    probe.send(35.0)
    spin_until(executor, lambda: node.guard.gate.value == 35.0, 2.0)
    assert near(dev, 0.0)()


def test_stop_ramps_to_zero_and_releases(ros_context: Any, executor: Any,
                                         tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    enable = dev.add_gpio('roll_enable', False)
    node = start(ros_context, executor, dev.dir, stop_ramp_s=0.2,
                 **{'enable.path': str(enable)})
    probe = Probe(ros_context, executor)
    assert spin_until(executor, lambda: probe.connected(node), 10.0)
    assert node.trigger_configure() == SUCCESS
    assert dev.gpio('roll_enable') is False
    assert node.trigger_activate() == SUCCESS
    assert dev.gpio('roll_enable') is True
    probe.send(50.0)
    assert spin_until(executor, near(dev, 0.5), 5.0)
    t0 = time.monotonic()
    node.stop()          # Ctrl-C / SIGTERM: what the runner calls
    assert time.monotonic() - t0 >= 0.15            # ramped, not stepped
    assert near(dev, 0.0)() and dev.gpio('roll_enable') is False
    assert node.dac is None and node.writes > 3


def test_faults_at_configure_keep_the_node_alive(ros_context: Any, executor: Any,
                                                 tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    node = start(ros_context, executor, dev.dir)
    probe = Probe(ros_context, executor)
    assert spin_until(executor, lambda: probe.connected(node), 10.0)
    dac = dev.output_file(ROLL_ACTUATOR)
    cell = dev.input_file(LOAD_CELL)
    # An unwritable DAC ('directory': refused even for root), a missing one, a missing and
    # an unreadable load cell: FAILURE with the reason, unconfigured, alive.
    for path, fault, why in ((dac, 'directory', 'out_voltage1_raw'),
                             (dac, 'missing', 'out_voltage1_raw'),
                             (cell, 'missing', 'in_voltage4_raw'),
                             (cell, 'garbage', 'in_voltage4_raw')):
        since = len(probe.statuses)
        dev.inject(path, fault)
        assert node.trigger_configure() == TransitionCallbackReturn.FAILURE, fault
        assert node.lifecycle_state == 'unconfigured'
        assert why in node.problem, node.problem
        assert spin_until(executor, lambda: probe.status('actuator', lambda s: s.level ==
                          DiagnosticStatus.ERROR and why in s.message, since) is not None,
                          5.0), (fault, why)
        assert node.trigger_activate() == TransitionCallbackReturn.FAILURE
        dev.heal(path)
    assert node.trigger_configure() == SUCCESS
    assert node.trigger_activate() == SUCCESS
    probe.send(10.0)
    assert spin_until(executor, near(dev, 0.1), 5.0)
    # A DAC that stops taking writes while active: stopped for a fault, ERROR.
    dev.inject(dac, 'directory')
    probe.send(20.0)
    assert spin_until(executor, lambda: bool(node.fault), 5.0)
    assert spin_until(executor, lambda: probe.status('actuator', lambda s: s.level ==
                      DiagnosticStatus.ERROR and 'fault' in s.message) is not None, 5.0)
    dev.heal(dac)
    assert node.trigger_deactivate() == SUCCESS
    assert node.trigger_activate() == SUCCESS and not node.fault


def test_the_load_cell(ros_context: Any, executor: Any, tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    node = start(ros_context, executor, dev.dir, **{'load_cell.recovery_samples': 1})
    probe = Probe(ros_context, executor)
    assert spin_until(executor, lambda: probe.connected(node), 10.0)
    assert spin_until(executor, lambda: probe.status('load_cell', lambda s: 'not read' in
                      s.message) is not None, 5.0)
    held = dev.set_input_volts(LOAD_CELL, 0.4)       # 40 N*m at 100 N*m/V
    assert node.trigger_configure() == SUCCESS      # read in every configured state
    assert spin_until(executor, lambda: len(probe.measured) >= 5, 10.0)
    for msg in probe.measured:
        assert list(msg.name) == ['roll_actuator'] and len(msg.effort) == 1
        assert msg.effort[0] == pytest.approx(held * 100.0, abs=1e-9)
        assert abs(msg.effort[0] - 40.0) <= 100.0 * ADC_LSB
        assert len(msg.position) == 0 and len(msg.velocity) == 0
    stamps = [stamp_to_ns(m.header.stamp) for m in probe.measured]
    assert stamps == sorted(stamps) and stamps[0] > 0
    # Stamped at the instants of its 100 Hz grid, as the LVDT drivers are (GridSampler), once.
    assert all(s % 10_000_000 == 0 for s in stamps) and len(set(stamps)) == len(stamps)
    assert spin_until(executor, lambda: probe.status('load_cell', lambda s: s.level ==
                      DiagnosticStatus.OK and s.message == 'ok') is not None, 5.0)

    cell = dev.input_file(LOAD_CELL)
    for expect, inject, heal in (
            ('unreadable', lambda: dev.inject(cell, 'garbage'), lambda: dev.heal(cell)),
            ('unreadable', lambda: dev.inject(cell, 'missing'), lambda: dev.heal(cell)),
            ('above_range', lambda: dev.set_input_volts(LOAD_CELL, 10.2),      # 1020 N*m
             lambda: dev.set_input_volts(LOAD_CELL, 0.4))):
        since = len(probe.statuses)
        inject()
        assert spin_until(executor, lambda: probe.status('load_cell', lambda s: s.message
                          .startswith(expect), since) is not None, 5.0), expect
        status = probe.status('load_cell', lambda s: s.message.startswith(expect), since)
        assert status is not None and status.level == DiagnosticStatus.ERROR
        t_fault = node.get_clock().now().nanoseconds
        n = len(probe.measured)
        spin_until(executor, lambda: False, 0.2)
        assert all(stamp_to_ns(m.header.stamp) < t_fault for m in probe.measured[n:])
        heal()
        assert spin_until(executor, lambda: any(stamp_to_ns(m.header.stamp) > t_fault
                                                for m in probe.measured), 5.0), expect
    assert all(abs(m.effort[0] - 40.0) <= 100.0 * ADC_LSB for m in probe.measured)


def test_moves_the_simulated_rig(ros_context: Any, executor: Any, tmp_path: Path) -> None:
    """sim_rig in devices mode in this process: the node's DAC moves the rig's roll actuator,
    its load cell reading of the rig comes back on disturbance/measured, and
    pressure_sensors publishes the rig's circuit pressures."""
    pytest.importorskip('canopen')
    from his_control.ros.pressure_sensors import PressureSensorsNode
    from his_control.ros.sim_rig import SimRigNode
    rig = SimRigNode(context=ros_context, parameter_overrides=[
        Parameter('devices.enabled', value=True),
        Parameter('devices.iio_dir', value=str(tmp_path / 'iio'))])
    executor.add_node(rig)
    assert rig.devices is not None
    device_dir = rig.devices.params.device_dir
    node = start(ros_context, executor, device_dir, command_timeout_s=1.0, autostart=True)
    assert node.lifecycle_state == 'active'
    pressures = PressureSensorsNode(context=ros_context, parameter_overrides=[
        Parameter('iio.device_dir', value=str(device_dir)),
        Parameter('stuck_time_s', value=60.0)])
    executor.add_node(pressures)
    probe = Probe(ros_context, executor)
    truth: list[JointState] = []
    probe.node.create_subscription(JointState, 'sim/truth', truth.append, DEEP)
    p: dict[str, list[FluidPressure]] = {'p1': [], 'p2': []}
    for name in p:
        probe.node.create_subscription(FluidPressure, f'his/pressure/{name}', p[name].append,
                                       DEEP)
    assert spin_until(executor, lambda: probe.connected(node) and len(truth) > 5, 20.0)

    def applied() -> float:
        return float(truth[-1].effort[3])         # sim/truth 'roll_actuator' effort, N*m
    assert list(truth[-1].name)[3] == 'roll_actuator'
    last_sent = 0.0

    def until(predicate: Callable[[], bool], timeout_s: float = 20.0) -> bool:
        nonlocal last_sent
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            if time.monotonic() - last_sent > 0.1:       # a command stream at 10 Hz
                probe.send(30.0)
                last_sent = time.monotonic()
            executor.spin_once(timeout_sec=0.01)
        return predicate()

    # 30 N*m: 0.3 V on the DAC, the rig applies it (to a DAC code).
    assert until(lambda: abs(applied() - 30.0) < 100.0 * DAC_LSB), applied()
    # The load cell reads the rig's moment back (to an ADC code).
    assert until(lambda: bool(probe.measured) and abs(probe.measured[-1].effort[0] - 30.0)
                 < 100.0 * (DAC_LSB + ADC_LSB))
    # The pressures: p0 +/- dp/2 around the 0.2 MPa precharge, dp = 5.9e5 Pa/rad x roll +
    # the HIS actuator's moment / 8e-4 m^3 (config/sim_rig.yaml circuit), from sim/truth.
    # Compared once the rig has settled (a reading and a truth sample are not simultaneous).

    def expected(sample: JointState) -> float:
        return 0.5 * (5.9e5 * sample.position[0] + sample.effort[1] / 8e-4)

    def settled() -> bool:
        last = [expected(m) for m in truth[-40:]]
        return len(p['p1']) > 10 and len(last) == 40 and max(last) - min(last) < 50.0
    assert until(settled, 60.0), [expected(m) for m in truth[-40::10]]
    dp_half = expected(truth[-1])
    assert p['p1'][-1].fluid_pressure == pytest.approx(2.0e5 + dp_half, abs=100.0)
    assert p['p2'][-1].fluid_pressure == pytest.approx(2.0e5 - dp_half, abs=100.0)
    assert p['p1'][-1].header.frame_id == 'his_circuit_p1'
    for name in p:
        assert pressures.channels[name].checker.state == 'ok'
    node.stop()
    assert spin_until(executor, lambda: abs(applied()) < 1e-9, 10.0)
