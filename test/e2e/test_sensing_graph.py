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

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PointStamped, Vector3Stamped  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from his_control.core.params import load_node_yaml  # noqa: E402
from his_control.resources import config_path  # noqa: E402
from his_control.orchestration.description import (LOOP, SIM_TIME, lockstep_rig,  # noqa: E402
                                                   start_loop)
from his_control.orchestration.graph import Graph  # noqa: E402
from his_control.orchestration.harness import GraphProbe  # noqa: E402
from his_control.ros.msgs import SENSOR_QOS, STATE_QOS, joint_state, stamp_to_ns  # noqa: E402
from his_control.core.units import NS  # noqa: E402

#: Wall time the graph may stand still (no sample answered) before a wait fails.
STALL_S = 30.0
RIG = lockstep_rig(2.0, 2.0)


class Probe(GraphProbe):
    """The harness's probe: records every estimate, measurement, displacement, truth sample
    and diagnostic (every number checked finite), and answers the rig's samples (see the
    module doc)."""

    def __init__(self, ctx: Any, graph: Graph) -> None:
        super().__init__(ctx, graph, 'probe', param_nodes=('sim_rig',))
        #: What a sample is answered on: 'truth' (at once: the start, nothing judged yet),
        #: 'estimate' (the estimate stamped with it), 'right' (the right displacement).
        self.pace = 'truth'
        self.answered = 0
        self.command = self.node.create_publisher(JointState, 'actuator/speed_cmd', STATE_QOS)
        self.estimate: list[tuple[int, float, float]] = self.record(
            JointState, 'roll/estimate', self._on_estimate)
        self.truth: list[tuple[int, float]] = self.record(
            JointState, 'sim/truth', self._on_truth, check_finite=False)
        self.measured = self.record_stamps(Vector3Stamped, 'roll/measured')
        for side in ('left', 'right'):
            self.record(PointStamped, f'lvdt/{side}/displacement', self._on_displacement(side),
                        SENSOR_QOS)

    def _answer(self, pace: str, stamp_ns: int) -> None:
        if pace == self.pace:
            self.command.publish(joint_state(stamp_ns, ['his_motor'], [0.0], [0.0], [0.0]))
            self.answered += 1

    def _on_displacement(self, side: str) -> Callable[[PointStamped], None]:
        def row(msg: PointStamped) -> None:
            if side == 'right':
                self._answer('right', stamp_to_ns(msg.header.stamp))
        return row

    def _on_estimate(self, msg: JointState) -> tuple[int, float, float]:
        stamp = stamp_to_ns(msg.header.stamp)
        self._answer('estimate', stamp)
        return stamp, msg.position[0], msg.position[1]

    def _on_truth(self, msg: JointState) -> tuple[int, float]:
        stamp = stamp_to_ns(msg.header.stamp)
        self._answer('truth', stamp)
        return stamp, msg.position[0]


def test_estimate_follows_the_rig_and_a_sensor_fault_flags_it(domain: Any, ros_context: Any,
                                                              tmp_path: Path) -> None:
    invalid_timeout_ns = int(load_node_yaml(config_path('roll_estimator.yaml'),
                                            'roll_estimator')['invalid_timeout_s'] * NS)
    with Graph(domain.domain_id, tmp_path / 'logs') as graph:
        # The probe first: the rig's first samples find it listening.
        probe = Probe(ros_context, graph)
        try:
            start_loop(graph, common=SIM_TIME, rig=RIG, names=LOOP[:4])

            def until(what: str, predicate: Callable[[], bool], timeout_s: float = 60.0) -> None:
                """An event: a reply, a flag (generous: it is not a speed limit)."""
                probe.wait(what, predicate, timeout_s)

            def until_rig(what: str, predicate: Callable[[], bool]) -> None:
                """A state the rig's samples lead to: as long as the samples are answered, on
                any machine; fails when none is for STALL_S."""
                probe.wait(f'{what} (no sample answered for {STALL_S} s)', predicate, STALL_S,
                           progress=lambda: probe.answered)

            until_rig('a valid estimate', lambda: bool(probe.estimate) and
                      probe.estimate[-1][2] > 0.5)
            # From here each sample waits for its estimate (the graph catches up first).
            probe.pace = 'estimate'
            until('the drop service', probe.drop.service_is_ready)
            probe.trigger(probe.drop)
            t_drop = probe.truth[-1][0]
            until_rig('3 s after the drop', lambda: probe.truth[-1][0] > t_drop + 3 * NS)
            truth = np.array(probe.truth)
            est = np.array([e for e in probe.estimate if t_drop < e[0] < probe.truth[-1][0]])
            # Lock step: every sample had its estimate before the rig stepped on.
            missing = set(truth[(truth[:, 0] > t_drop) & (truth[:, 0] < probe.truth[-1][0]),
                                0]) - set(est[:, 0])
            assert not missing, f'{len(missing)} samples without an estimate'
            true_at = np.interp(est[:, 0], truth[:, 0], truth[:, 1])
            assert np.degrees(np.max(truth[:, 1])) == pytest.approx(4.56, abs=0.05)
            assert np.all(est[:, 2] > 0.5), f'{np.sum(est[:, 2] < 0.5)} invalid estimates'
            rms = math.degrees(float(np.sqrt(np.mean((est[:, 1] - true_at) ** 2))))
            assert rms < 0.05, f'estimate rms error {rms:.4f} deg'

            # Inject a fault: the left LVDT reads NaN. The left driver falls silent, so from
            # now on a sample waits for the right driver only.
            probe.pace = 'right'
            until('the parameter service', probe.params['sim_rig'].services_are_ready)
            probe.set_params('sim_rig', {'fault_left.mode': 'nan'})
            until_rig('the estimate flagged invalid', lambda: probe.estimate[-1][2] < 0.5)
            # Predicting only once the measurements stopped, valid up to invalid_timeout_s
            # after the last one and invalid after it (on the stamps: the whole time line).
            t_meas = max(probe.measured)
            after = [(t, v) for t, _, v in probe.estimate if t > t_meas]
            assert after, 'no prediction after the last measurement'
            assert all(v > 0.5 for t, v in after if t <= t_meas + invalid_timeout_ns)
            assert all(v < 0.5 for t, v in after if t > t_meas + invalid_timeout_ns)
            left = 'lvdt_left: sensor'
            until('the fault on /diagnostics',
                  lambda: (d := probe.latest(left)) is not None and d.level == 2 and
                  'nan' in d.message)

            probe.set_params('sim_rig', {'fault_left.mode': 'none'})
            until_rig('a valid estimate again', lambda: probe.estimate[-1][2] > 0.5)
            graph.check_alive()
        finally:
            probe.close()
    assert probe.nonfinite == [], f'non-finite values published on {set(probe.nonfinite)}'
