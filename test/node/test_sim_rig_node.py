"""sim_rig with real rclpy: commands in, samples out, services, parameters, /clock."""
from __future__ import annotations

import math
import time
from typing import Any

import pytest
from conftest import spin_until, spin_while_progress

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import Vector3Stamped, WrenchStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from his_control.ros.msgs import SENSOR_QOS, STATE_QOS, joint_state, stamp_to_ns  # noqa: E402
from his_control.ros.sim_rig import SimRigNode  # noqa: E402

DEEP = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)


class Probe:
    """A node that records what sim_rig publishes and can command it."""

    def __init__(self, ctx: Any, executor: Any) -> None:
        self.node = rclpy.create_node('probe', context=ctx)
        executor.add_node(self.node)
        self.msgs: dict[str, list[Any]] = {k: [] for k in (
            'left', 'right', 'actuator', 'p1', 'truth', 'clock')}
        sub = self.node.create_subscription
        sub(Vector3Stamped, 'lvdt/left/raw', self.msgs['left'].append, SENSOR_QOS)
        sub(Vector3Stamped, 'lvdt/right/raw', self.msgs['right'].append, SENSOR_QOS)
        sub(JointState, 'actuator/state', self.msgs['actuator'].append, STATE_QOS)
        sub(FluidPressure, 'his/pressure/p1', self.msgs['p1'].append, STATE_QOS)
        # Deep: the rig steps on its own thread, at 4-10x real time in sim-time tests, and
        # does not wait for this executor (a short queue would lose the drop's peak).
        sub(JointState, 'sim/truth', self.msgs['truth'].append, DEEP)
        sub(Clock, '/clock', self.msgs['clock'].append, 10)
        self.cmd = self.node.create_publisher(JointState, 'actuator/speed_cmd', STATE_QOS)
        self.dist = self.node.create_publisher(WrenchStamped, 'disturbance/roll_moment',
                                               STATE_QOS)

    def command(self, speed: float, stamp_ns: int) -> None:
        self.cmd.publish(joint_state(stamp_ns, ['his_motor'], [0.0], [speed], [0.0]))


def make_rig(ctx: Any, executor: Any, **overrides: Any) -> SimRigNode:
    node = SimRigNode(context=ctx, parameter_overrides=[
        Parameter(k.replace('__', '.'), value=v) for k, v in overrides.items()])
    executor.add_node(node)
    return node


def call(executor: Any, client: Any) -> Trigger.Response:
    assert spin_until(executor, client.service_is_ready, 5.0)
    future = client.call_async(Trigger.Request())
    assert spin_until(executor, future.done, 5.0)
    return future.result()


def test_publishes_samples_and_follows_commands(ros_context: Any, executor: Any) -> None:
    rig = make_rig(ros_context, executor)
    probe = Probe(ros_context, executor)
    assert spin_until(executor, lambda: len(probe.msgs['left']) > 20
                      and len(probe.msgs['truth']) > 20 and len(probe.msgs['p1']) > 5, 10.0)
    left = probe.msgs['left'][-1]
    assert left.header.frame_id == 'lvdt_left' and abs(left.vector.x) < 0.1   # at rest: noise
    # Real time: sample stamps agree with the other nodes' clocks (a 0.2 s offset once made
    # every estimate look stale to the controller's watchdog).
    age_s = (probe.node.get_clock().now().nanoseconds - stamp_to_ns(left.header.stamp)) / 1e9
    assert -0.01 < age_s < 0.05
    assert probe.msgs['p1'][-1].fluid_pressure == pytest.approx(2.0e5, rel=1e-3)
    # Command the motor at 30 rad/s for 0.5 s, refreshing the command like a controller.
    start = time.monotonic()
    while time.monotonic() - start < 0.5:
        probe.command(30.0, rig.get_clock().now().nanoseconds)
        executor.spin_once(timeout_sec=0.005)
    state = probe.msgs['actuator'][-1]
    assert list(state.name) == ['his_motor', 'his_piston']
    assert state.velocity[0] == pytest.approx(30.0, rel=0.05)
    assert state.position[1] > 0.001                       # the piston moved out
    truth = probe.msgs['truth'][-1]
    assert truth.position[0] < 0.0                         # anti-roll: negative roll
    # No command any more: the motor stops after command_timeout_s (0.1 s).
    n_before = len(probe.msgs['actuator'])
    assert spin_until(executor, lambda: len(probe.msgs['actuator']) > n_before + 60, 5.0)
    assert probe.msgs['actuator'][-1].velocity[0] == pytest.approx(0.0, abs=1e-3)


def test_bad_commands_are_ignored(ros_context: Any, executor: Any) -> None:
    rig = make_rig(ros_context, executor)
    probe = Probe(ros_context, executor)
    assert spin_until(executor, lambda: len(probe.msgs['actuator']) > 5, 10.0)
    start = time.monotonic()
    while time.monotonic() - start < 0.4:
        now = rig.get_clock().now().nanoseconds
        probe.command(float('nan'), now)
        probe.command(float('inf'), now)
        probe.command(200.0, now - 5 * 10**9)               # stale
        probe.command(200.0, 0)                             # unstamped
        executor.spin_once(timeout_sec=0.005)
    assert all(m.position[1] == 0.0 and m.velocity[0] == 0.0 for m in probe.msgs['actuator'])
    assert rig.rig.command_gate.rejected >= 8


def test_drop_test_and_reset_services(ros_context: Any, executor: Any) -> None:
    rig = make_rig(ros_context, executor, publish_clock=True, real_time_factor=4.0)
    probe = Probe(ros_context, executor)
    drop = probe.node.create_client(Trigger, '/sim_rig/drop_test')
    reset = probe.node.create_client(Trigger, '/sim_rig/reset')
    res = call(executor, drop)
    assert res.success and 'N*m' in res.message
    t_drop = rig.rig.drop_start_ns
    # The rig runs free at 4x on its own thread, in this process: a loaded machine leaves this
    # executor a backlog of up to the queue's depth behind it, which it works through (the
    # waits last as long as samples keep coming in).
    truth = probe.msgs['truth']
    assert spin_while_progress(executor, lambda: bool(truth) and
                               stamp_to_ns(truth[-1].header.stamp) > t_drop + 10**9,
                               lambda: len(truth), 10.0)
    peak = max(m.position[0] for m in probe.msgs['truth'])
    assert math.degrees(peak) == pytest.approx(4.56, abs=0.05)
    assert probe.msgs['clock'], '/clock is published in sim-time mode'
    assert call(executor, reset).success
    t_reset = rig.rig.t_ns          # every sample stamped later comes after the reset

    def after() -> list[Any]:
        return [m for m in probe.msgs['truth'] if stamp_to_ns(m.header.stamp) > t_reset]
    assert spin_while_progress(executor, lambda: len(after()) > 10, lambda: len(truth), 10.0)
    assert all(abs(m.position[0]) < 1e-9 for m in after())      # at rest from the reset on


def test_parameter_changes(ros_context: Any, executor: Any) -> None:
    rig = make_rig(ros_context, executor)
    probe = Probe(ros_context, executor)
    res = rig.set_parameters([Parameter('physics_rate_hz', value=2000.0)])[0]
    assert not res.successful and 'read-only' in res.reason     # start-only: read-only
    res = rig.set_parameters([Parameter('fault_left.mode', value='melted')])[0]
    assert not res.successful and 'one of' in res.reason
    res = rig.set_parameters([Parameter('actuator.max_speed_rad_s', value=-3.0)])[0]
    assert not res.successful
    assert rig.binding.value.fault_left.mode == 'none'
    res = rig.set_parameters([Parameter('fault_left.mode', value='out_of_stroke')])[0]
    assert res.successful
    n = len(probe.msgs['left'])
    assert spin_until(executor, lambda: len(probe.msgs['left']) > n + 5, 5.0)
    assert probe.msgs['left'][-1].vector.x == pytest.approx(10.5)


def test_bad_model_file_refused(ros_context: Any, tmp_path: Any) -> None:
    from his_control.core.errors import HisControlError
    bad = tmp_path / 'bad.yaml'
    bad.write_text('num: [1.0, 2.0, 3.0]\nden: [1.0, 1.0]\ninput_unit: N*m\noutput_unit: rad\n')
    with pytest.raises(HisControlError, match='improper'):
        SimRigNode(context=ros_context,
                   parameter_overrides=[Parameter('model_file', value=str(bad))])


def test_lockstep_waits_for_the_command_of_each_sample(ros_context: Any,
                                                       executor: Any) -> None:
    rig = make_rig(ros_context, executor, publish_clock=True, real_time_factor=10.0,
                   lockstep=True, lockstep_timeout_s=0.2)
    probe = Probe(ros_context, executor)
    answered: list[int] = []

    def answer(msg: JointState) -> None:      # a controller: one command per sample
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        probe.command(0.0, stamp)
        answered.append(stamp)
    sub = probe.node.create_subscription(JointState, 'sim/truth', answer, STATE_QOS)
    assert spin_until(executor, lambda: len(answered) > 200, 20.0)
    assert rig._lockstep_misses <= 1                     # the first sample may wait
    # Without answers the rig steps on only after each timeout, and counts the misses.
    probe.node.destroy_subscription(sub)
    n, start = len(probe.msgs['truth']), time.monotonic()
    assert spin_until(executor, lambda: rig._lockstep_misses >= 3, 5.0)
    samples_per_s = (len(probe.msgs['truth']) - n) / (time.monotonic() - start)
    assert samples_per_s < 1.0 / 0.2 + 2.0


def test_lockstep_waits_for_a_moment_stream_and_lets_it_stop(ros_context: Any,
                                                             executor: Any) -> None:
    """While roll moments come one a sample (an FVI sweep), the lock step waits for each
    sample's moment as well as its command: a late moment is applied at its own sample, never
    held over from the one before. When the stream stops the rig waits one timeout, then
    for the command alone."""
    rig = make_rig(ros_context, executor, publish_clock=True, real_time_factor=10.0,
                   lockstep=True, lockstep_timeout_s=0.5)
    probe = Probe(ros_context, executor)
    pending: list[int] = []
    sent: dict[int, float] = {}
    streaming = [True]

    def answer(msg: JointState) -> None:      # a controller at once, a sweep a tick later
        stamp = stamp_to_ns(msg.header.stamp)
        probe.command(0.0, stamp)
        if streaming[0]:
            pending.append(stamp)

    def late_moment() -> None:
        while pending:
            stamp = pending.pop(0)
            sent[stamp] = 1.0 + (stamp // 5_000_000) % 7      # N*m, a new value each sample
            msg = WrenchStamped()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
            msg.header.frame_id = 'roll_actuator'
            msg.wrench.torque.x = sent[stamp]
            probe.dist.publish(msg)
    probe.node.create_subscription(JointState, 'sim/truth', answer, STATE_QOS)
    probe.node.create_timer(0.003, late_moment)
    assert spin_until(executor, lambda: len(sent) > 200, 30.0)
    misses = rig._lockstep_misses
    # sim/truth effort of 'roll_actuator': the moment the rig applied over the step to it.
    truth = probe.msgs['truth']
    col = list(truth[0].name).index('roll_actuator')
    applied = {stamp_to_ns(m.header.stamp): m.effort[col] for m in truth}
    period = 5_000_000
    checked = [s for s in sorted(sent)[5:-5] if s + period in applied]
    assert len(checked) > 150
    wrong = [(s, sent[s], applied[s + period]) for s in checked
             if applied[s + period] != sent[s]]
    assert wrong == [], f'{len(wrong)} samples stepped without their moment: {wrong[:3]}'
    assert misses <= 1
    # The stream stops: one timeout, then the rig steps on the commands alone.
    streaming[0] = False
    n = len(probe.msgs['truth'])
    assert spin_until(executor, lambda: len(probe.msgs['truth']) > n + 100, 20.0)
    assert rig._lockstep_misses <= misses + 1
