"""roll_estimator with real rclpy: displacement pairs and actuator states in, estimates out."""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PointStamped, Vector3Stamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from his_control.core.lvdt.geometry import displacements  # noqa: E402
from his_control.ros.msgs import (CLOCK_QOS, SENSOR_QOS, STATE_QOS, joint_state,  # noqa: E402
                                  ns_to_stamp, stamp_to_ns)
from his_control.ros.roll_estimator import RollEstimatorNode  # noqa: E402

NAMES = ['roll', 'estimate_valid', 'x1', 'x2', 'd']


class Probe:
    """Publishes LVDT displacements and actuator states; records the estimator's output."""

    def __init__(self, ctx: Any, executor: Any) -> None:
        self.node = rclpy.create_node('probe', context=ctx)
        executor.add_node(self.node)
        self.executor = executor
        self.msgs: dict[str, list[Any]] = {k: [] for k in (
            'measured', 'estimate', 'cov', 'diag')}
        sub = self.node.create_subscription
        sub(Vector3Stamped, 'roll/measured', self.msgs['measured'].append, STATE_QOS)
        sub(JointState, 'roll/estimate', self.msgs['estimate'].append, STATE_QOS)
        sub(Float64MultiArray, 'roll/estimate/covariance', self.msgs['cov'].append, STATE_QOS)
        sub(DiagnosticArray, '/diagnostics', self.msgs['diag'].append, STATE_QOS)
        pub = self.node.create_publisher
        self.left = pub(PointStamped, 'lvdt/left/displacement', SENSOR_QOS)
        self.right = pub(PointStamped, 'lvdt/right/displacement', SENSOR_QOS)
        self.actuator = pub(JointState, 'actuator/state', STATE_QOS)
        self.command = pub(JointState, 'actuator/speed_cmd', STATE_QOS)
        self.clock = pub(Clock, '/clock', CLOCK_QOS)
        self.sent: list[int] = []

    def now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def displacement(self, side: str, t_ns: int, z_m: float) -> None:
        msg = PointStamped()
        msg.header.stamp = ns_to_stamp(t_ns)
        msg.header.frame_id = f'lvdt_{side}'
        msg.point.z = z_m
        (self.left if side == 'left' else self.right).publish(msg)

    def pair(self, t_ns: int, roll_rad: float, lever_arm_m: float = 0.5) -> None:
        zl, zr = displacements(roll_rad, lever_arm_m)
        self.displacement('left', t_ns, zl)
        self.displacement('right', t_ns, zr)
        self.sent.append(t_ns)

    def piston(self, t_ns: int, position_m: float, speed_m_s: float = 0.0) -> None:
        self.actuator.publish(joint_state(t_ns, ['his_motor', 'his_piston'],
                                          [0.0, position_m], [0.0, speed_m_s], [0.0, 0.0]))


SIM_T0_NS = 1_000 * 1_000_000_000      #: where the probe's clock starts


def stream_on_sim_time(probe: Probe, est: RollEstimatorNode, samples: int, roll,
                       rate_hz: float = 200.0, rng: np.random.Generator | None = None,
                       t0: int = SIM_T0_NS) -> int:
    """``samples`` pairs (roll(t) + noise) and actuator states on the probe's own clock: the
    estimator runs on sim time, the probe publishes ``/clock`` before each sample and waits
    for that sample's estimate. A stalled machine stalls the clock too, so the estimator's
    timeouts never see a gap the stream did not make (in real time a 1-2 s stall of this
    process made predictions and then an invalid estimate). Starts after ``t0``; returns the
    last sample's stamp."""
    period_ns = int(1e9 / rate_hz)
    advance_clock(probe, est, t0)
    t = t0
    for k in range(1, samples + 1):
        t = t0 + k * period_ns
        advance_clock(probe, est, t)
        noise = rng.normal(0.0, 1.4e-4) if rng is not None else 0.0
        probe.piston(t, 0.0)
        probe.pair(t, roll(t / 1e9) + noise)
        assert spin_until(probe.executor, lambda: any(
            stamp_to_ns(m.header.stamp) >= t for m in probe.msgs['estimate'][-3:]), 10.0), k
    return t


def advance_clock(probe: Probe, est: RollEstimatorNode, t_ns: int) -> None:
    """Publish ``/clock`` = ``t_ns`` and spin until the estimator's clock has it (its sim-time
    timers then fire)."""
    clock = Clock()
    clock.clock = ns_to_stamp(t_ns)
    probe.clock.publish(clock)
    assert spin_until(probe.executor, lambda: est.get_clock().now().nanoseconds >= t_ns, 10.0)
    probe.executor.spin_once(timeout_sec=0.0)


def make_estimator(ctx: Any, executor: Any, **overrides: Any) -> RollEstimatorNode:
    node = RollEstimatorNode(context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()])
    executor.add_node(node)
    return node


def all_numbers(probe: Probe) -> list[float]:
    out: list[float] = []
    for m in probe.msgs['measured']:
        out += [m.vector.x, m.vector.y, m.vector.z]
    for m in probe.msgs['estimate']:
        out += list(m.position) + list(m.velocity) + list(m.effort)
    for m in probe.msgs['cov']:
        out += list(m.data)
    return out


def wait_connected(executor: Any, probe: Probe) -> None:
    assert spin_until(executor, lambda: probe.left.get_subscription_count() > 0 and
                      probe.right.get_subscription_count() > 0 and
                      probe.node.count_publishers('roll/estimate') > 0, 5.0)


def test_estimate_follows_the_measurements(ros_context: Any, executor: Any) -> None:
    # On the probe's clock: a loaded test machine cannot turn a late sample into predictions.
    est = make_estimator(ros_context, executor, measurement_timeout_s=1.0,
                         invalid_timeout_s=2.0, use_sim_time=True)
    probe = Probe(ros_context, executor)
    wait_connected(executor, probe)
    stream_on_sim_time(probe, est, 300, lambda t: 0.02, rng=np.random.default_rng(1))
    assert spin_until(executor, lambda: len(probe.msgs['estimate']) > 100
                      and len(probe.msgs['diag']) > 0, 5.0)
    last = probe.msgs['estimate'][-1]
    assert list(last.name) == NAMES and last.header.frame_id == 'base_link'
    assert last.position[0] == pytest.approx(0.02, abs=5e-4)         # filtered roll
    assert abs(last.velocity[0]) < 0.01                                 # at rest
    assert last.position[1] == 1.0                                      # valid
    assert last.position[2] == pytest.approx(last.position[0], abs=1e-12)   # x1 = roll
    assert last.effort[0] == last.position[4]                           # d, also in 'roll'
    assert all(s > 0.0 for s in last.effort[2:])                        # 1-sigma
    # Every estimate carries the stamp of the pair it came from.
    stamps = [stamp_to_ns(m.header.stamp) for m in probe.msgs['estimate']]
    assert set(stamps) <= set(probe.sent)
    measured = probe.msgs['measured'][-1]
    assert measured.header.frame_id == 'base_link'
    assert measured.vector.x == pytest.approx(0.02, abs=1e-3)
    assert measured.vector.y == 0.0 and measured.vector.z == 0.0
    cov = probe.msgs['cov'][-1]
    assert [(d.label, d.size) for d in cov.layout.dim] == [('rows', 3), ('cols', 3)]
    P = np.array(cov.data).reshape(3, 3)
    np.testing.assert_array_equal(P, P.T)
    assert np.sqrt(P[0, 0]) == pytest.approx(last.effort[2], rel=1e-12)
    # The diagnostics (1 Hz) catch up with what was streamed: wait for one that says so,
    # rather than reading whichever came last.

    def paired(msg: DiagnosticArray) -> int:
        values = {kv.key: kv.value for kv in msg.status[0].values}
        return int(values['samples_paired'])
    assert spin_until(executor, lambda: any(paired(m) > 100 for m in probe.msgs['diag']),
                      10.0), [paired(m) for m in probe.msgs['diag']]
    diag = next(m for m in probe.msgs['diag'] if paired(m) > 100)
    status = diag.status[0]
    assert status.name == 'roll_estimator: estimate'
    values = {kv.key: kv.value for kv in status.values}
    assert values['mean_nis'] != 'n/a'
    assert est.core.filter.stats.updates > 100


def test_gap_predicts_then_flags_invalid(ros_context: Any, executor: Any) -> None:
    # On the probe's clock: the gap is the one the probe makes, never a stall of the machine.
    est = make_estimator(ros_context, executor, measurement_timeout_s=0.1,
                         invalid_timeout_s=0.6, use_sim_time=True)
    probe = Probe(ros_context, executor)
    wait_connected(executor, probe)
    last_sent = stream_on_sim_time(probe, est, 160,
                                   lambda t: 0.01 * math.sin(2.0 * math.pi * 0.5 * t),
                                   rng=np.random.default_rng(2))
    assert last_sent == probe.sent[-1]
    t = last_sent
    while t < last_sent + 1_000_000_000:      # 1 s of the probe's clock without measurements
        t += 5_000_000
        advance_clock(probe, est, t)
    assert spin_until(executor, lambda: probe.msgs['estimate'] and any(
        stamp_to_ns(m.header.stamp) > last_sent + 900_000_000
        for m in probe.msgs['estimate']), 5.0)
    assert spin_until(executor, lambda: probe.msgs['diag'] and probe.msgs['diag'][-1]
                      .status[0].level == DiagnosticStatus.ERROR, 3.0)
    at_last = [m for m in probe.msgs['estimate'] if stamp_to_ns(m.header.stamp) == last_sent]
    preds = [m for m in probe.msgs['estimate'] if stamp_to_ns(m.header.stamp) > last_sent]
    assert at_last and at_last[0].position[1] == 1.0
    ages = np.array([(stamp_to_ns(m.header.stamp) - last_sent) / 1e9 for m in preds])
    valid = np.array([m.position[1] for m in preds])
    assert ages.min() > 0.09                                  # only after the timeout
    assert np.all(valid[ages < 0.55] == 1.0) and np.all(valid[ages > 0.65] == 0.0)
    assert np.all(np.diff(ages) > 0.0)                        # a steady stream, in order
    # A steady stream (100 Hz when the machine keeps up; loose bounds for a loaded one).
    assert len(preds) > 10 and np.diff(ages).max() < 0.3
    sigma_d = np.array([m.effort[4] for m in preds])
    assert np.all(np.diff(sigma_d) > 0.0) and sigma_d[0] > at_last[0].effort[4]
    # No measurement is invented in the gap: roll/measured only carries the pairs sent.
    assert {stamp_to_ns(m.header.stamp) for m in probe.msgs['measured']} <= set(probe.sent)
    # Measurements again: the filter restarts (stale) and is valid after its warm-up.
    n_before = len(probe.msgs['estimate'])
    stream_on_sim_time(probe, est, 200, lambda t: 0.0, t0=t)
    assert spin_until(executor, lambda: any(
        m.position[1] == 1.0 for m in probe.msgs['estimate'][n_before:]), 3.0)


def test_parameter_changes_are_checked(ros_context: Any, executor: Any) -> None:
    est = make_estimator(ros_context, executor)
    ok = est.set_parameters([Parameter('measurement_noise_rad', value=3e-4),
                             Parameter('gate_sigma', value=4.0)])
    assert all(r.successful for r in ok)
    assert est.core.filter.R[0, 0] == pytest.approx(9e-8)
    assert est.core.params.gate_sigma == 4.0
    for name, value, reason in (('measurement_noise_rad', -1.0, 'measurement_noise_rad'),
                                ('model_file', 'models/other.yaml', 'read-only'),
                                ('invalid_timeout_s', 0.01, 'must exceed'),
                                ('estimate_disturbance', False, 'read-only')):
        (res,) = est.set_parameters([Parameter(name, value=value)])
        assert not res.successful and reason in res.reason, (name, res.reason)
    assert est.core.params.gate_sigma == 4.0 and est.get_parameter('gate_sigma').value == 4.0
    assert est.get_parameter('model_file').value == 'models/paper_t0.yaml'


def test_faulty_sequences_never_publish_nan(ros_context: Any, executor: Any) -> None:
    est = make_estimator(ros_context, executor, measurement_timeout_s=0.05,
                         invalid_timeout_s=0.2)
    probe = Probe(ros_context, executor)
    wait_connected(executor, probe)
    rng = np.random.default_rng(3)
    for k in range(300):
        t = probe.now_ns()
        kind = k % 12
        if kind == 0:
            probe.pair(t - 3_000_000_000, 0.01)                     # back in time
        elif kind == 1:
            probe.displacement('left', t, 0.9)                      # impossible pair
            probe.displacement('right', t, -0.9)
        elif kind == 2:
            probe.pair(t, 0.2 * rng.choice([-1.0, 1.0]))            # 1000-sigma spike
        elif kind == 3:
            probe.displacement('left', t, 0.001)                    # one side only
        elif kind == 4:
            probe.piston(t, 5.0, 1e6)                               # absurd actuator state
        elif kind == 5:
            probe.command.publish(joint_state(t, ['other'], [0.0], [1.0], [0.0]))
            probe.actuator.publish(joint_state(t, ['his_motor'], [0.0], [0.0], [0.0]))
        elif kind == 6:
            probe.pair(t, 0.01)
            probe.pair(t, 0.011)                                    # duplicate stamp
        else:
            probe.piston(t, float(rng.normal(0.0, 0.02)), float(rng.normal(0.0, 0.1)))
            probe.pair(t, 0.01 + rng.normal(0.0, 1e-4))
        if k % 97 == 50:                                            # gaps: predict only
            stop = time.monotonic() + 0.3
            while time.monotonic() < stop:
                executor.spin_once(timeout_sec=0.005)
        for _ in range(4):                                          # take what was sent
            executor.spin_once(timeout_sec=0.002)
    assert spin_until(executor, lambda: len(probe.msgs['diag']) >= 2, 3.0)
    numbers = all_numbers(probe)
    assert len(probe.msgs['estimate']) > 50 and len(numbers) > 1000
    assert np.all(np.isfinite(numbers))
    stats = est.core.filter.stats
    assert stats.total_resets > 0 and stats.outliers > 0 and est.core.samples_refused > 0
    assert est.core.filter.piston.refused > 0
    assert any(m.position[1] == 0.0 for m in probe.msgs['estimate'])
