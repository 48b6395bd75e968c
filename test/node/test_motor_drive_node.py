"""motor_drive with real rclpy, in-process, against SimulatedCia402Drive on python-can's
in-process ``virtual`` bus (the node's CanopenDrive and the simulated drive on one channel),
and once with the analog backend on a simulated sysfs: lifecycle to operation enabled, speed
commands in rad/s, actuator/state in SI, the command timeout, refused commands, the e-stop,
and each fault with what the motor did and how it recovers.

Every wait is on an event (a state of the simulated drive, a message, a count) with a timeout
that only bounds a failure."""
from __future__ import annotations

import functools
import math
import time
import uuid
from pathlib import Path
from typing import Any, Callable

import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')
can = pytest.importorskip('can')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from his_control.core.errors import ConfigError  # noqa: E402
from his_control.io.canopen_drive import CanopenDriveConfig  # noqa: E402
from his_control.ros.motor_drive import (STATUS_NAME, CanopenParams,  # noqa: E402
                                         MotorDriveNode)
from his_control.ros.msgs import STATE_QOS, joint_state  # noqa: E402
from his_control.sim.cia402_drive import SimulatedCia402Drive  # noqa: E402
from his_control.sim.iio_device import (DRIVE_ENABLE, MOTOR_COUNTER,  # noqa: E402
                                        SPEED_COMMAND, rig_device)

NODE = 4
COUNTS = 10000.0
#: Bounds a failure only.
WAIT_S = 10.0
SUCCESS = TransitionCallbackReturn.SUCCESS
FAILURE = TransitionCallbackReturn.FAILURE
#: Supervision timeouts long enough that a stall of this (loaded) process is not a fault.
CANOPEN = dict(interface='virtual', node_id=NODE, counts_per_rev=COUNTS,
               heartbeat_period_ms=50, heartbeat_timeout_s=2.0, tpdo_period_ms=10,
               pdo_timeout_s=2.0, sdo_timeout_s=0.5, host_heartbeat_timeout_ms=2000)


class Bench:
    """The node, a probe node (commands, e-stop, services, what comes back) and, for the
    CANopen backend, the simulated drive."""

    def __init__(self, ctx: Any, executor: Any, sim: bool = True,
                 **params: Any) -> None:
        self.channel = f'motor-drive-{uuid.uuid4().hex}'
        self.sim: SimulatedCia402Drive | None = None
        if sim:
            self.sim = SimulatedCia402Drive(can.Bus(interface='virtual', channel=self.channel),
                                            NODE, counts_per_rev=COUNTS).start()
        values: dict[str, Any] = {f'canopen.{k}': v for k, v in CANOPEN.items()}
        values['canopen.channel'] = self.channel
        values.update({k.replace('__', '.'): v for k, v in params.items()})
        self.executor = executor
        self.probe = rclpy.create_node('probe', context=ctx)
        executor.add_node(self.probe)
        try:
            self.node = MotorDriveNode(context=ctx, parameter_overrides=[
                Parameter(k, value=v) for k, v in values.items()])
        except BaseException:
            self.close()
            raise
        executor.add_node(self.node)
        self.states: list[JointState] = []
        self.diags: list[DiagnosticStatus] = []
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.probe.create_subscription(JointState, 'actuator/state', self.states.append, deep)
        self.probe.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, deep)
        self.cmd = self.probe.create_publisher(JointState, 'actuator/speed_cmd', STATE_QOS)
        self.estop = self.probe.create_publisher(Bool, 'actuator/estop', STATE_QOS)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.diags += [s for s in msg.status if s.name == STATUS_NAME]

    def close(self) -> None:
        if self.sim is not None:
            self.sim.stop()

    # --- helpers --------------------------------------------------------------------------
    def spin(self, predicate: Callable[[], bool], timeout_s: float = WAIT_S) -> bool:
        return spin_until(self.executor, predicate, timeout_s)

    def now(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def send(self, speed: float, stamp_ns: int | None = None) -> None:
        self.cmd.publish(joint_state(self.now() if stamp_ns is None else stamp_ns,
                                     ['his_motor'], [0.0], [speed], [0.0]))

    def stream(self, speed: float, until: Callable[[], bool],
               timeout_s: float = WAIT_S) -> bool:
        """Publish ``speed`` every 10 ms (as the controller would) until ``until()``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send(speed)
            if self.spin(until, 0.01):
                return True
        return until()

    def call(self, service: str) -> Trigger.Response:
        client = self.probe.create_client(Trigger, f'/motor_drive/{service}')
        assert self.spin(client.service_is_ready)
        future = client.call_async(Trigger.Request())
        assert self.spin(future.done, 30.0)
        return future.result()

    def speed(self) -> float:
        assert self.sim is not None
        return self.sim.commanded_speed_rad_s()

    def sim_state(self, state: str) -> Callable[[], bool]:
        assert self.sim is not None
        sim = self.sim
        return lambda: sim.state == state

    def diag(self, level: bytes, text: str = '') -> Callable[[], bool]:
        """A /diagnostics status at ``level`` whose message holds ``text`` arrived."""
        return lambda: any(s.level == level and text in s.message for s in self.diags)

    def running(self, speed: float = 10.0) -> None:
        """Configured, active, and the motor following ``speed``."""
        assert self.node.trigger_configure() == SUCCESS, self.node.problem
        assert self.node.trigger_activate() == SUCCESS, self.node.problem
        assert self.sim_state('operation_enabled')()
        assert self.stream(speed, lambda: abs(self.speed() - speed) < 1e-3)


@pytest.fixture
def bench_factory(ros_context: Any, executor: Any) -> Any:
    made: list[Bench] = []

    def make(**kw: Any) -> Bench:
        b = Bench(ros_context, executor, **kw)
        made.append(b)
        return b
    yield make
    for b in made:
        b.node.destroy_node()      # quick stop, disable, close: before the bus goes
        b.close()


# --- the mapping of the backend's configuration ---------------------------------------------
def test_canopen_parameters_are_the_backends_fields() -> None:
    import dataclasses
    ours = {f.name: f.default for f in dataclasses.fields(CanopenParams)}
    theirs = {f.name: f.default for f in dataclasses.fields(CanopenDriveConfig)}
    assert ours == theirs
    assert CanopenParams().config() == CanopenDriveConfig()


# --- running ---------------------------------------------------------------------------------
def test_configure_activate_command_and_state(bench_factory: Any) -> None:
    b = bench_factory()
    assert b.node.trigger_configure() == SUCCESS
    assert b.sim.state == 'switch_on_disabled' and b.sim.mode_of_operation == 3
    assert 'node 4' in b.node.identity.description
    assert b.node.trigger_activate() == SUCCESS
    assert b.sim.state == 'operation_enabled' and b.speed() == 0.0
    # A command reaches the drive in rad/s (10000 counts/rev, velocity in counts/s).
    assert b.stream(12.5, lambda: abs(b.speed() - 12.5) < 1e-3)
    assert b.sim.target_velocity_units == round(12.5 * COUNTS / (2 * math.pi))
    assert b.stream(-40.0, lambda: abs(b.speed() + 40.0) < 1e-3)
    # actuator/state carries the drive's feedback in SI, with sim_rig's joints.
    b.sim.set_feedback(3.0, 1.5, torque_nm=0.25)

    def fed() -> bool:
        return bool(b.states) and abs(b.states[-1].position[0] - 3.0) < 1e-3
    assert b.stream(-40.0, fed)
    msg = b.states[-1]
    assert list(msg.name) == ['his_motor', 'his_piston']
    lead = b.node.binding.value.lead_m_per_rev
    assert lead == 0.005                                         # from rig.yaml
    assert msg.position[1] == pytest.approx(3.0 / (2 * math.pi) * lead, abs=1e-6)
    assert msg.velocity[0] == pytest.approx(1.5, abs=1e-3)
    assert msg.velocity[1] == pytest.approx(1.5 / (2 * math.pi) * lead, abs=1e-6)
    assert msg.effort[0] == pytest.approx(0.25, abs=0.01)
    stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
    assert 0 <= b.now() - stamp < 5 * 10**9
    assert b.stream(-40.0, b.diag(DiagnosticStatus.OK, 'active: ok'))


def test_no_command_for_longer_than_the_timeout_stops_the_motor(bench_factory: Any) -> None:
    b = bench_factory()
    b.running(20.0)
    t_last = time.monotonic()
    b.send(20.0)
    assert b.spin(lambda: b.speed() == 0.0)
    elapsed = time.monotonic() - t_last
    assert elapsed >= b.node.binding.value.command_timeout_s       # 0.1 s, never sooner
    assert b.node.last.reason == 'timeout' and b.sim.state == 'operation_enabled'
    assert b.spin(b.diag(DiagnosticStatus.WARN, 'no fresh speed command'))
    assert b.stream(5.0, lambda: abs(b.speed() - 5.0) < 1e-3)     # and moves again


def test_malformed_and_future_commands_are_refused_and_counted(bench_factory: Any) -> None:
    b = bench_factory()
    b.running(0.0)
    bad = [joint_state(b.now(), ['his_motor'], [0.0], [math.nan], [0.0]),
           joint_state(b.now(), ['roll'], [0.0], [30.0], [0.0]),
           JointState(),
           joint_state(b.now(), ['his_motor'], [0.0], [30.0, 1.0], [0.0])]
    for msg in bad:
        b.cmd.publish(msg)
    b.send(30.0, stamp_ns=b.now() + 10**9)                        # 1 s ahead of the clock
    assert b.spin(lambda: b.node._refusals.malformed == 4 and b.node._refusals.refused == 1)
    assert b.node.guard.accepted == 1                             # the 0.0 of running()
    assert b.sim.target_velocity_units == 0 and b.speed() == 0.0
    assert b.node.guard.gate.counts['future'] == 1

    def counted() -> bool:
        return any(v.key == 'malformed_messages' and v.value == '4'
                   for s in b.diags for v in s.values)
    assert b.spin(counted)


def test_estop_by_topic_latches_until_released_and_reset(bench_factory: Any) -> None:
    b = bench_factory()
    b.running(10.0)
    b.estop.publish(Bool(data=True))
    assert b.stream(10.0, b.sim_state('quick_stop_active'))
    assert b.speed() == 0.0 and b.node.last.reason == 'estop'
    res = b.call('reset_estop')
    assert not res.success and 'still asserted' in res.message
    b.estop.publish(Bool(data=False))
    assert b.stream(10.0, lambda: not b.node.guard.estop_input)
    assert b.node.guard.estop_latched and b.speed() == 0.0        # released: still latched
    assert b.spin(b.diag(DiagnosticStatus.WARN, 'e-stop latched (actuator/estop)'))
    res = b.call('reset_estop')
    assert res.success, res.message
    assert b.spin(b.sim_state('operation_enabled'))
    assert b.stream(10.0, lambda: abs(b.speed() - 10.0) < 1e-3)


def test_estop_by_service_latches_and_blocks_activation(bench_factory: Any) -> None:
    b = bench_factory()
    b.running(10.0)
    assert b.call('estop').success
    assert b.spin(b.sim_state('quick_stop_active')) and b.speed() == 0.0
    assert not b.stream(10.0, lambda: b.speed() != 0.0, timeout_s=0.3)
    assert b.node.trigger_deactivate() == SUCCESS
    assert b.node.trigger_activate() == FAILURE                   # latched: refused
    assert 'e-stop latched' in b.node.problem
    assert b.spin(b.sim_state('switch_on_disabled'))
    assert b.call('reset_estop').success
    assert b.node.trigger_activate() == SUCCESS
    assert b.stream(10.0, lambda: abs(b.speed() - 10.0) < 1e-3)


def test_deactivate_quick_stops_then_disables(bench_factory: Any) -> None:
    b = bench_factory()
    b.running(10.0)
    calls: list[str] = []
    drive = b.node.drive
    for name in ('quick_stop', 'disable'):
        method = getattr(drive, name)

        @functools.wraps(method)
        def spy(now_ns: int, method: Any = method, name: str = name) -> None:
            calls.append(name)
            method(now_ns)
        setattr(drive, name, spy)
    assert b.node.trigger_deactivate() == SUCCESS
    assert calls == ['quick_stop', 'disable']
    assert b.spin(b.sim_state('switch_on_disabled')) and b.speed() == 0.0
    assert not b.stream(10.0, lambda: b.sim.state != 'switch_on_disabled', timeout_s=0.3)
    assert b.node.trigger_cleanup() == SUCCESS and b.node.drive is None


# --- faults ----------------------------------------------------------------------------------
def test_a_drive_that_does_not_answer_fails_configure_and_the_node_lives(
        bench_factory: Any) -> None:
    b = bench_factory(canopen__node_id=NODE + 1)                  # nobody there
    assert b.node.trigger_configure() == FAILURE
    assert 'node 5 does not answer' in b.node.problem
    assert b.node.lifecycle_state == 'unconfigured' and b.node.drive is None
    assert b.spin(b.diag(DiagnosticStatus.ERROR, 'node 5 does not answer'))
    assert b.node.trigger_configure() == FAILURE                  # may be retried
    assert b.sim.state == 'switch_on_disabled'                    # the other drive untouched


def test_autostart_with_a_refused_configuration_is_an_error(ros_context: Any,
                                                            executor: Any) -> None:
    with pytest.raises(ConfigError, match='eds_path'):
        Bench(ros_context, executor, sim=False, autostart=True,
              canopen__eds_path='/no/such.eds')


def test_heartbeat_lost_stops_the_motor_until_deactivate_activate(bench_factory: Any) -> None:
    b = bench_factory()
    b.running(8.0)
    b.sim.inject('heartbeat_stop')
    assert b.stream(8.0, lambda: 'heartbeat lost' in b.node.fault)
    assert b.spin(b.sim_state('switch_on_disabled')) and b.speed() == 0.0
    assert b.spin(b.diag(DiagnosticStatus.ERROR, 'heartbeat lost'))
    assert not b.stream(8.0, lambda: b.speed() != 0.0, timeout_s=0.3)   # commands ignored
    b.sim.clear()
    assert b.spin(lambda: b.node.feedback is not None and not b.node.feedback.problems)
    assert b.node.trigger_deactivate() == SUCCESS
    assert b.node.trigger_activate() == SUCCESS
    assert b.node.fault == '' and b.spin(b.sim_state('operation_enabled'))
    assert b.stream(8.0, lambda: abs(b.speed() - 8.0) < 1e-3)


def test_pdo_stopped_stops_the_motor_until_fault_reset_and_activate(
        bench_factory: Any) -> None:
    b = bench_factory()
    b.running(8.0)
    b.sim.inject('pdo_stop')
    assert b.stream(8.0, lambda: 'PDO overdue' in b.node.fault)
    assert b.spin(b.sim_state('switch_on_disabled')) and b.speed() == 0.0
    assert b.spin(b.diag(DiagnosticStatus.ERROR, 'PDO overdue'))
    res = b.call('fault_reset')
    assert not res.success and 'PDO overdue' in res.message       # not gone yet
    b.sim.clear()
    assert b.spin(lambda: not b.node.feedback.problems)
    res = b.call('fault_reset')
    assert res.success, res.message
    assert b.node.lifecycle_state == 'inactive'
    assert b.spin(b.sim_state('switch_on_disabled'))
    assert b.node.trigger_activate() == SUCCESS
    assert b.stream(8.0, lambda: abs(b.speed() - 8.0) < 1e-3)


def test_drive_fault_with_emcy_stops_the_motor_until_cleared_reset_activated(
        bench_factory: Any) -> None:
    b = bench_factory()
    b.running(8.0)
    # The ERROR goes out with the stop itself, not at the next 1 Hz status: what the node
    # had published when its fault was set is checked inside the same call.
    published: list[DiagnosticArray] = []
    said_with_stop: list[bool] = []
    publish, stop = b.node.pub_diag.publish, b.node._stop_for_fault

    def spy_publish(msg: DiagnosticArray) -> None:
        published.append(msg)
        publish(msg)

    def spy_stop(reason: str) -> None:
        before = len(published)
        stop(reason)
        said_with_stop.append(any(s.level == DiagnosticStatus.ERROR and reason in s.message
                                  for m in published[before:] for s in m.status))
    b.node.pub_diag.publish, b.node._stop_for_fault = spy_publish, spy_stop
    b.sim.inject('fault', 0x2310)
    # The first poll may see the fault reaction before the EMCY: both are problems.
    assert b.stream(8.0, lambda: b.node.fault != '' and any(
        'EMCY 0x2310' in p for p in b.node.feedback.problems))
    assert b.spin(b.sim_state('fault')) and b.speed() == 0.0
    assert said_with_stop[0], 'the fault was not published with the stop'

    def reported() -> bool:
        return any(s.level == DiagnosticStatus.ERROR and
                   any(v.key == 'problems' and 'EMCY 0x2310' in v.value for v in s.values)
                   for s in b.diags)
    assert b.spin(reported)
    assert b.node.trigger_deactivate() == SUCCESS
    assert b.node.trigger_activate() == FAILURE                   # latched: reset first
    assert 'fault_reset first' in b.node.problem
    assert not b.call('fault_reset').success                      # the cause is still there
    assert b.sim.state == 'fault'
    b.sim.clear()
    res = b.call('fault_reset')
    assert res.success, res.message
    assert b.spin(b.sim_state('switch_on_disabled')) and b.node.lifecycle_state == 'inactive'
    assert b.node.trigger_activate() == SUCCESS
    assert b.stream(8.0, lambda: abs(b.speed() - 8.0) < 1e-3)
    b.diags.clear()
    assert b.stream(8.0, b.diag(DiagnosticStatus.OK, 'active: ok'))
    assert b.node.faults == 1


def test_an_emcy_after_the_fault_state_joins_the_error_at_once(bench_factory: Any) -> None:
    """The drive's fault state (its statusword TPDO) before its EMCY: the motor stops on the
    state, and the EMCY that comes later is added to the ERROR and said at once (a supervisor
    waiting for the EMCY hears it; CI's loaded machine once saw this order, and the ERROR
    never named the EMCY). Each kind of problem joins once: the fault text stops growing."""
    b = bench_factory()
    b.running(8.0)
    sim = b.sim
    held: list[int] = []
    send = sim._send_emcy
    sim._send_emcy = held.append                       # the EMCY held back: state first
    sim.inject('fault', 0x2310)
    assert b.stream(8.0, lambda: 'drive in fault' in b.node.fault)
    assert 'EMCY' not in b.node.fault and held == [0x2310]
    assert b.spin(b.sim_state('fault')) and b.speed() == 0.0
    published: list[DiagnosticArray] = []
    publish = b.node.pub_diag.publish

    def spy_publish(msg: DiagnosticArray) -> None:
        published.append(msg)
        publish(msg)
    b.node.pub_diag.publish = spy_publish
    sim._send_emcy = send
    send(held[0])                                      # the EMCY, late
    assert b.spin(lambda: 'EMCY 0x2310' in b.node.fault)
    # Said by the tick that saw it (in the same callback), not at the next 1 Hz status.
    assert any(s.name == STATUS_NAME and s.level == DiagnosticStatus.ERROR
               and 'EMCY 0x2310' in s.message for m in published for s in m.status)
    assert b.node.fault.startswith('drive in fault')
    text = b.node.fault
    assert not b.stream(8.0, lambda: b.node.fault != text, timeout_s=0.5)
    assert b.node.faults == 1 and b.speed() == 0.0


# --- the analog backend ----------------------------------------------------------------------
def test_analog_backend_on_a_simulated_sysfs(bench_factory: Any, tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    b = bench_factory(sim=False, backend='analog', **{
        'analog.dac_device_dir': str(dev.dir), 'analog.dac_channel': SPEED_COMMAND,
        'analog.dac_bits': 16, 'analog.dac_signed': False, 'analog.rpm_per_volt': 300.0,
        'analog.counter_path': str(dev.counter_file(MOTOR_COUNTER)),
        'analog.counts_per_rev': 4096.0,
        'analog.enable_path': str(dev.gpio_file(DRIVE_ENABLE))})
    assert b.node.trigger_configure() == SUCCESS, b.node.problem
    assert dev.gpio(DRIVE_ENABLE) is False and dev.output_volts(SPEED_COMMAND) == 0.0
    assert b.node.trigger_activate() == SUCCESS, b.node.problem
    assert dev.gpio(DRIVE_ENABLE) is True
    volts = 10.0 / (300.0 * 2 * math.pi / 60)                    # 10 rad/s at 300 rpm/V
    lsb = 20.0 / 65536

    def at(v: float) -> Callable[[], bool]:
        return lambda: abs((dev.output_volts(SPEED_COMMAND) or 0.0) - v) <= lsb
    assert b.stream(10.0, at(volts))
    dev.set_count(MOTOR_COUNTER, 2048)                            # half a turn

    def half_turn() -> bool:
        return bool(b.states) and abs(b.states[-1].position[0] - math.pi) < 1e-9
    assert b.stream(10.0, half_turn)
    assert b.states[-1].position[1] == pytest.approx(0.0025)       # half the lead
    assert b.node.trigger_deactivate() == SUCCESS
    assert dev.output_volts(SPEED_COMMAND) == pytest.approx(0.0, abs=lsb)
    assert dev.gpio(DRIVE_ENABLE) is False
