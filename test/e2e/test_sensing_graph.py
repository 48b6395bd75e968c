"""Rig, both LVDT drivers and the estimator as separate processes; then a sensor fault.

The estimate follows the true roll through a drop; an LVDT fault injected in the rig makes
the driver stop publishing, the estimate go invalid and the fault appear on /diagnostics;
nothing non-finite is ever published; clearing the fault brings the estimate back.

The rig runs on sim time (``/clock``, the other nodes on ``use_sim_time``) in lock step with
this test's probe, which stands in for the controller: it answers each sample with a zero
speed command (the motor held, as with no controller) once the graph has taken the sample
(the estimate for it; while the left LVDT is faulted, the right driver's displacement). So no
sample is late, lost or skipped however slow or loaded the machine, and every figure is
judged on the stamps (rig time). In real time a loaded machine starved the graph: samples
lost, the filter restarting (about ten invalid estimates after the drop), the fault's flag
late.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
from conftest import spin_until, spin_while_progress

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PointStamped, Vector3Stamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from his_control.core.params import load_node_yaml  # noqa: E402
from his_control.resources import config_path  # noqa: E402
from his_control.orchestration.description import (LOOP, SIM_TIME, lockstep_rig,  # noqa: E402
                                                   start_loop)
from his_control.orchestration.graph import Graph  # noqa: E402
from his_control.ros.msgs import SENSOR_QOS, STATE_QOS, joint_state, stamp_to_ns  # noqa: E402
from his_control.core.units import NS  # noqa: E402

#: Wall time the graph may stand still (no sample answered) before a wait fails.
STALL_S = 30.0
RIG = lockstep_rig(2.0, 2.0)


def _numbers(msg: Any) -> list[float]:
    if isinstance(msg, JointState):
        return [*msg.position, *msg.velocity, *msg.effort]
    if isinstance(msg, Vector3Stamped):
        return [msg.vector.x, msg.vector.y, msg.vector.z]
    return [msg.point.x, msg.point.y, msg.point.z]


class Probe:
    """Records every estimate, measurement, displacement, truth sample and diagnostic, and
    answers the rig's samples (see the module doc)."""

    def __init__(self, ctx: Any, executor: Any) -> None:
        self.node = rclpy.create_node('probe', context=ctx)
        executor.add_node(self.node)
        self.nonfinite: list[str] = []
        self.estimate: list[tuple[int, float, float]] = []
        self.measured: list[int] = []
        self.truth: list[tuple[int, float]] = []
        self.diag: dict[str, tuple[int, str]] = {}
        #: What a sample is answered on: 'truth' (at once: the start, nothing judged yet),
        #: 'estimate' (the estimate stamped with it), 'right' (the right displacement).
        self.pace = 'truth'
        self.answered = 0
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        sub = self.node.create_subscription
        sub(JointState, 'roll/estimate', self._on_estimate, qos)
        sub(JointState, 'sim/truth', self._on_truth, qos)
        sub(Vector3Stamped, 'roll/measured', self._on_measured, qos)
        for side in ('left', 'right'):
            sub(PointStamped, f'lvdt/{side}/displacement', self._on_displacement(side),
                SENSOR_QOS)
        sub(DiagnosticArray, '/diagnostics', self._on_diag, qos)
        self.command = self.node.create_publisher(JointState, 'actuator/speed_cmd', STATE_QOS)
        self.drop = self.node.create_client(Trigger, 'sim_rig/drop_test')
        self.rig_params = AsyncParameterClient(self.node, 'sim_rig')

    def _answer(self, pace: str, stamp_ns: int) -> None:
        if pace == self.pace:
            self.command.publish(joint_state(stamp_ns, ['his_motor'], [0.0], [0.0], [0.0]))
            self.answered += 1

    def _check(self, topic: str) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            if not all(math.isfinite(v) for v in _numbers(msg)):
                self.nonfinite.append(topic)
        return callback

    def _on_displacement(self, side: str) -> Callable[[PointStamped], None]:
        check = self._check(f'lvdt/{side}/displacement')

        def callback(msg: PointStamped) -> None:
            check(msg)
            if side == 'right':
                self._answer('right', stamp_to_ns(msg.header.stamp))
        return callback

    def _on_estimate(self, msg: JointState) -> None:
        self._check('roll/estimate')(msg)
        stamp = stamp_to_ns(msg.header.stamp)
        self.estimate.append((stamp, msg.position[0], msg.position[1]))
        self._answer('estimate', stamp)

    def _on_measured(self, msg: Vector3Stamped) -> None:
        self._check('roll/measured')(msg)
        self.measured.append(stamp_to_ns(msg.header.stamp))

    def _on_truth(self, msg: JointState) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        self.truth.append((stamp, msg.position[0]))
        self._answer('truth', stamp)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self.diag[status.name] = (int.from_bytes(status.level, 'little'), status.message)


def test_estimate_follows_the_rig_and_a_sensor_fault_flags_it(domain: Any, ros_context: Any,
                                                              executor: Any,
                                                              tmp_path: Path) -> None:
    invalid_timeout_ns = int(load_node_yaml(config_path('roll_estimator.yaml'),
                                            'roll_estimator')['invalid_timeout_s'] * NS)
    # The probe first: the rig's first samples find it listening.
    probe = Probe(ros_context, executor)
    with Graph(domain.domain_id, tmp_path / 'logs') as graph:
        start_loop(graph, common=SIM_TIME, rig=RIG, names=LOOP[:4])

        def until(what: str, predicate: Callable[[], bool], timeout_s: float = 60.0) -> None:
            """An event: a reply, a flag (generous: it is not a speed limit)."""
            graph.check_alive()
            assert spin_until(executor, predicate, timeout_s), what

        def answered() -> int:
            graph.check_alive()
            return probe.answered

        def until_rig(what: str, predicate: Callable[[], bool]) -> None:
            """A state the rig's samples lead to: as long as the samples are answered, on
            any machine; fails when none is for STALL_S."""
            assert spin_while_progress(executor, predicate, answered, STALL_S), \
                f'{what}: no sample answered for {STALL_S} s'

        until_rig('a valid estimate', lambda: bool(probe.estimate) and
                  probe.estimate[-1][2] > 0.5)
        # From here each sample waits for its estimate (the graph catches up first).
        probe.pace = 'estimate'
        until('the drop service', probe.drop.service_is_ready)
        future = probe.drop.call_async(Trigger.Request())
        until('the drop', future.done)
        t_drop = probe.truth[-1][0]
        until_rig('3 s after the drop', lambda: probe.truth[-1][0] > t_drop + 3 * NS)
        truth = np.array(probe.truth)
        est = np.array([e for e in probe.estimate if t_drop < e[0] < probe.truth[-1][0]])
        # Lock step: every sample had its estimate before the rig stepped on.
        missing = set(truth[(truth[:, 0] > t_drop) & (truth[:, 0] < probe.truth[-1][0]), 0]) \
            - set(est[:, 0])
        assert not missing, f'{len(missing)} samples without an estimate'
        true_at = np.interp(est[:, 0], truth[:, 0], truth[:, 1])
        assert np.degrees(np.max(truth[:, 1])) == pytest.approx(4.56, abs=0.05)
        assert np.all(est[:, 2] > 0.5), f'{np.sum(est[:, 2] < 0.5)} invalid estimates'
        rms = math.degrees(float(np.sqrt(np.mean((est[:, 1] - true_at) ** 2))))
        assert rms < 0.05, f'estimate rms error {rms:.4f} deg'

        # Inject a fault: the left LVDT reads NaN. The left driver falls silent, so from
        # now on a sample waits for the right driver only.
        probe.pace = 'right'
        until('the parameter service', probe.rig_params.services_are_ready)
        future = probe.rig_params.set_parameters([Parameter('fault_left.mode', value='nan')])
        until('the fault parameter', future.done)
        assert future.result().results[0].successful
        until_rig('the estimate flagged invalid', lambda: probe.estimate[-1][2] < 0.5)
        # Predicting only once the measurements stopped, valid up to invalid_timeout_s after
        # the last one and invalid after it (on the stamps: the whole rig time line).
        t_meas = max(probe.measured)
        after = [(t, v) for t, _, v in probe.estimate if t > t_meas]
        assert after, 'no prediction after the last measurement'
        assert all(v > 0.5 for t, v in after if t <= t_meas + invalid_timeout_ns)
        assert all(v < 0.5 for t, v in after if t > t_meas + invalid_timeout_ns)
        until('the fault on /diagnostics',
              lambda: probe.diag.get('lvdt_driver: left', (0, ''))[0] == 2 and
              'nan' in probe.diag['lvdt_driver: left'][1])

        future = probe.rig_params.set_parameters([Parameter('fault_left.mode', value='none')])
        until('the fault cleared', future.done)
        until_rig('a valid estimate again', lambda: probe.estimate[-1][2] > 0.5)
        graph.check_alive()
    assert probe.nonfinite == [], f'non-finite values published on {set(probe.nonfinite)}'
