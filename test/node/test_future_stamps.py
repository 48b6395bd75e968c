"""Issue 13: stamps ahead of the receiver's clock are refused and counted by every node that
gates on stamps (rig, drivers, estimator, controller); the controller acts on fresh estimates
only and never works through a backlog."""
from __future__ import annotations

from typing import Any

import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PointStamped, Vector3Stamped, WrenchStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState, TimeReference  # noqa: E402

from his_control.ros.lqr_controller import LqrControllerNode  # noqa: E402
from his_control.ros.lvdt_driver import LvdtDriverNode  # noqa: E402
from his_control.ros.msgs import (SENSOR_QOS, STATE_QOS, joint_state, ns_to_stamp,  # noqa: E402
                                  stamp_to_ns)
from his_control.ros.roll_estimator import RollEstimatorNode  # noqa: E402
from his_control.ros.sim_rig import SimRigNode  # noqa: E402
from his_control.core.units import NS  # noqa: E402

DEEP = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


class Probe:
    """Publishes to the nodes and records what they publish (diagnostics by status name)."""

    def __init__(self, ctx: Any, executor: Any) -> None:
        self.node = rclpy.create_node('probe', context=ctx)
        executor.add_node(self.node)
        self.executor = executor
        self.diag: dict[str, dict[str, str]] = {}
        self.got: dict[str, list[Any]] = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, DEEP)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            self.diag[s.name] = {kv.key: kv.value for kv in s.values}

    def record(self, cls: Any, topic: str, qos: Any = DEEP) -> list[Any]:
        self.got[topic] = []
        self.node.create_subscription(cls, topic, self.got[topic].append, qos)
        return self.got[topic]

    def now(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def counter(self, status: str, key: str, at_least: int, timeout_s: float = 10.0) -> int:
        """Spin until the node's /diagnostics shows ``key`` >= at_least; its value."""
        spin_until(self.executor, lambda: int(self.diag.get(status, {}).get(key, -1)) >=
                   at_least, timeout_s)
        return int(self.diag.get(status, {}).get(key, -1))


def _matched(executor: Any, pub: Any) -> None:
    assert spin_until(executor, lambda: pub.get_subscription_count() > 0, 10.0)


def test_rig_refuses_future_commands_and_disturbances(ros_context: Any, executor: Any) -> None:
    """Issue 13: one 200 rad/s command stamped 20 s ahead was held for 20 s (piston on the end
    stop) and every controller command after it refused; one an hour ahead until a reset; a
    disturbance 8 s ahead was applied for 8.5 s; a publisher whose clock runs ahead the same."""
    rig = SimRigNode(context=ros_context)
    executor.add_node(rig)
    probe = Probe(ros_context, executor)
    truth = probe.record(JointState, 'sim/truth')
    cmd = probe.node.create_publisher(JointState, 'actuator/speed_cmd', STATE_QOS)
    dist = probe.node.create_publisher(WrenchStamped, 'disturbance/roll_moment', STATE_QOS)
    _matched(executor, cmd)
    _matched(executor, dist)
    assert spin_until(executor, lambda: len(truth) > 5, 10.0)
    for ahead_ns in (20 * NS, 3600 * NS):
        cmd.publish(joint_state(probe.now() + ahead_ns, ['his_motor'], [0.0], [200.0], [0.0]))
    w = WrenchStamped()
    w.header.stamp = ns_to_stamp(probe.now() + 8 * NS)
    w.wrench.torque.x = 50.0
    dist.publish(w)
    # A publisher whose clock runs 0.5 s ahead: every command refused, none moves the motor.
    for _ in range(10):
        cmd.publish(joint_state(probe.now() + NS // 2, ['his_motor'], [0.0], [200.0], [0.0]))
        spin_until(executor, lambda: False, 0.01)
    assert probe.counter('sim_rig: rig', 'commands_rejected_future', 12) == 12
    assert probe.counter('sim_rig: rig', 'disturbances_rejected_future', 1) == 1
    n = len(truth)
    assert spin_until(executor, lambda: len(truth) > n + 20, 10.0)
    # his_motor effort = the speed command in force, roll_actuator effort = the disturbance
    assert all(m.effort[2] == 0.0 and m.effort[3] == 0.0 for m in truth)
    assert all(m.position[1] == 0.0 for m in truth)                    # the piston never moved
    # The controller's commands are taken at once (none is 'older than the one in force').
    end = probe.now() + NS // 5
    while probe.now() < end:
        cmd.publish(joint_state(probe.now(), ['his_motor'], [0.0], [30.0], [0.0]))
        spin_until(executor, lambda: False, 0.005)
    assert any(m.effort[2] == 30.0 for m in truth)
    assert rig.rig.command_gate.counts['out_of_order'] == 0


def test_driver_refuses_a_future_sample(ros_context: Any, executor: Any) -> None:
    """A raw sample stamped ahead was published, and every real one after it was refused as
    'time going backwards' (then withheld for the recovery)."""
    drv = LvdtDriverNode(context=ros_context, parameter_overrides=[
        Parameter('side', value='left'), Parameter('recovery_samples', value=2)])
    executor.add_node(drv)
    probe = Probe(ros_context, executor)
    out = probe.record(PointStamped, 'lvdt/left/displacement', SENSOR_QOS)
    raw = probe.node.create_publisher(Vector3Stamped, 'lvdt/left/raw', SENSOR_QOS)
    _matched(executor, raw)

    def sample(stamp_ns: int, volts: float) -> None:
        msg = Vector3Stamped()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.header.frame_id = 'lvdt_left'
        msg.vector.x = volts
        raw.publish(msg)
        spin_until(executor, lambda: False, 0.005)
    for k in range(10):
        sample(probe.now(), 0.01 * (k % 2))
    assert spin_until(executor, lambda: len(out) >= 5, 5.0)
    future = probe.now() + 20 * NS
    sample(future, 0.0)
    n = len(out)
    for k in range(10):
        sample(probe.now(), 0.01 * (k % 2))
    assert spin_until(executor, lambda: len(out) >= n + 8, 5.0)
    assert all(stamp_to_ns(m.header.stamp) < future for m in out)
    assert drv.checker.counts['time_backwards'] == 0
    assert probe.counter('lvdt_driver: sensor', 'future_samples_refused', 1) == 1


def test_estimator_refuses_future_samples(ros_context: Any, executor: Any) -> None:
    """A pair stamped ahead would pass for the newest: every real pair after it a time jump
    (a filter reset each)."""
    est = RollEstimatorNode(context=ros_context)
    executor.add_node(est)
    probe = Probe(ros_context, executor)
    out = probe.record(JointState, 'roll/estimate')
    pubs = {s: probe.node.create_publisher(PointStamped, f'lvdt/{s}/displacement',
                                           SENSOR_QOS) for s in ('left', 'right')}
    for pub in pubs.values():
        _matched(executor, pub)

    def pair(stamp_ns: int) -> None:
        for side, pub in pubs.items():
            msg = PointStamped()
            msg.header.stamp = ns_to_stamp(stamp_ns)
            msg.header.frame_id = f'lvdt_{side}'
            pub.publish(msg)
        spin_until(executor, lambda: False, 0.005)
    for _ in range(20):
        pair(probe.now())
    assert spin_until(executor, lambda: len(out) >= 10, 5.0)
    future = probe.now() + 20 * NS
    pair(future)
    n = len(out)
    for _ in range(20):
        pair(probe.now())
    assert spin_until(executor, lambda: len(out) >= n + 15, 5.0)
    assert all(stamp_to_ns(m.header.stamp) < future for m in out)
    assert est.core.filter.stats.resets['time_jump'] == 0
    assert probe.counter('roll_estimator: estimate', 'stamps_refused_future', 2) == 2


class Controller:
    """lqr_controller, active, tracing each command to its estimate; estimates and piston."""

    def __init__(self, ctx: Any, executor: Any, **params: Any) -> None:
        self.ctrl = LqrControllerNode(context=ctx, parameter_overrides=[
            Parameter('autostart', value=True), Parameter('mode', value='active'),
            Parameter('publish_command_source', value=True)] + [
            Parameter(k, value=v) for k, v in params.items()])
        executor.add_node(self.ctrl)
        self.executor = executor
        self.probe = Probe(ctx, executor)
        self.sources = self.probe.record(TimeReference, 'actuator/speed_cmd/source')
        self.est = self.probe.node.create_publisher(JointState, 'roll/estimate', STATE_QOS)
        self.act = self.probe.node.create_publisher(JointState, 'actuator/state', STATE_QOS)
        _matched(executor, self.est)
        _matched(executor, self.act)

    def piston(self) -> None:
        self.act.publish(joint_state(self.probe.now(), ['his_motor', 'his_piston'],
                                     [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]))

    def estimate(self, stamp_ns: int) -> None:
        msg = joint_state(stamp_ns, ['roll', 'estimate_valid', 'x1', 'x2', 'd'],
                          [0.03, 1.0, 0.03, 0.0, 0.0], [0.0] * 5, [0.0] * 5)
        msg.header.frame_id = 'base_link'
        self.est.publish(msg)

    def commanded(self) -> list[int]:
        """The estimate stamps the commands were made from."""
        return [stamp_to_ns(s.time_ref) for s in self.sources]


def test_controller_refuses_future_and_stale_estimates(ros_context: Any,
                                                       executor: Any) -> None:
    """Queued estimates were turned into commands with no age check: an estimate older than
    estimate_max_age_s on arrival, or stamped ahead of the clock, makes no command."""
    c = Controller(ros_context, executor)
    c.piston()
    spin_until(executor, lambda: False, 0.05)
    fresh = c.probe.now()
    c.estimate(fresh)
    assert spin_until(executor, lambda: fresh in c.commanded(), 5.0)
    status = 'lqr_controller: controller'
    stale = c.probe.now() - NS // 5                 # 0.2 s old on arrival
    c.estimate(stale)
    assert c.probe.counter(status, 'estimates_dropped_stale', 1) == 1
    future = c.probe.now() + 20 * NS
    c.estimate(future)
    assert c.probe.counter(status, 'estimates_refused_future', 1) == 1
    assert stale not in c.commanded() and future not in c.commanded()


def test_controller_never_works_through_a_backlog(ros_context: Any, executor: Any) -> None:
    """Ten estimates queued while the controller was busy made ten commands, the oldest
    first; only the newest makes one now."""
    c = Controller(ros_context, executor, estimate_max_age_s=5.0)
    c.piston()
    spin_until(executor, lambda: False, 0.05)
    first = c.probe.now()
    c.estimate(first)
    assert spin_until(executor, lambda: first in c.commanded(), 5.0)
    n = len(c.sources)
    stamps = [c.probe.now() + k for k in range(10)]
    for t in stamps:                                # queued: the controller does not spin
        c.estimate(t)
    assert spin_until(executor, lambda: stamps[-1] in c.commanded(), 5.0)
    spin_until(executor, lambda: False, 0.2)        # anything else in flight arrives
    assert c.commanded()[n:] == [stamps[-1]]


def test_estimate_age_bound_follows_a_run_time_change(ros_context: Any,
                                                      executor: Any) -> None:
    """estimate_max_age_s changed at run time applies to the next estimate."""
    c = Controller(ros_context, executor)
    c.piston()
    spin_until(executor, lambda: False, 0.05)
    old = c.probe.now() - NS // 5                   # 0.2 s old: dropped at 0.05 s
    c.estimate(old)
    assert c.probe.counter('lqr_controller: controller', 'estimates_dropped_stale', 1) == 1
    assert c.ctrl.set_parameters([Parameter('estimate_max_age_s', value=1.0)])[0].successful
    c.piston()
    older = c.probe.now() - NS // 5
    c.estimate(older)
    assert spin_until(executor, lambda: older in c.commanded(), 5.0)
    assert old not in c.commanded()
