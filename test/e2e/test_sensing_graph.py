"""Rig, both LVDT drivers and the estimator as separate processes; then a sensor fault.

The estimate follows the true roll through a drop; an LVDT fault injected in the rig makes
the driver stop publishing, the estimate go invalid and the fault appear on /diagnostics;
nothing non-finite is ever published; clearing the fault brings the estimate back.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PointStamped, Vector3Stamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from his_control.resources import config_path  # noqa: E402
from his_control.ros.graph import Graph  # noqa: E402
from his_control.ros.msgs import SENSOR_QOS, stamp_to_ns  # noqa: E402


def _numbers(msg: Any) -> list[float]:
    if isinstance(msg, JointState):
        return [*msg.position, *msg.velocity, *msg.effort]
    if isinstance(msg, Vector3Stamped):
        return [msg.vector.x, msg.vector.y, msg.vector.z]
    return [msg.point.x, msg.point.y, msg.point.z]


class Probe:
    """Records every estimate, measurement, displacement, truth sample and diagnostic."""

    def __init__(self, ctx: Any, executor: Any) -> None:
        self.node = rclpy.create_node('probe', context=ctx)
        executor.add_node(self.node)
        self.nonfinite: list[str] = []
        self.estimate: list[tuple[int, float, float]] = []
        self.truth: list[tuple[int, float]] = []
        self.diag: dict[str, tuple[int, str]] = {}
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        sub = self.node.create_subscription
        sub(JointState, 'roll/estimate', self._on_estimate, qos)
        sub(JointState, 'sim/truth', self._on_truth, qos)
        sub(Vector3Stamped, 'roll/measured', self._check('roll/measured'), qos)
        for side in ('left', 'right'):
            sub(PointStamped, f'lvdt/{side}/displacement',
                self._check(f'lvdt/{side}/displacement'), SENSOR_QOS)
        sub(DiagnosticArray, '/diagnostics', self._on_diag, qos)
        self.drop = self.node.create_client(Trigger, 'sim_rig/drop_test')
        self.rig_params = AsyncParameterClient(self.node, 'sim_rig')

    def _check(self, topic: str) -> Callable[[Any], None]:
        def callback(msg: Any) -> None:
            if not all(math.isfinite(v) for v in _numbers(msg)):
                self.nonfinite.append(topic)
        return callback

    def _on_estimate(self, msg: JointState) -> None:
        self._check('roll/estimate')(msg)
        self.estimate.append((stamp_to_ns(msg.header.stamp), msg.position[0], msg.position[1]))

    def _on_truth(self, msg: JointState) -> None:
        self.truth.append((stamp_to_ns(msg.header.stamp), msg.position[0]))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self.diag[status.name] = (int.from_bytes(status.level, 'little'), status.message)


def test_estimate_follows_the_rig_and_a_sensor_fault_flags_it(domain: Any, ros_context: Any,
                                                              executor: Any,
                                                              tmp_path: Path) -> None:
    with Graph(domain.domain_id, tmp_path / 'logs') as graph:
        graph.start('sim_rig', params_files=[config_path('sim_rig.yaml')])
        for side in ('left', 'right'):
            graph.start('lvdt_driver', name=f'lvdt_{side}',
                        params_files=[config_path('lvdt_driver.yaml')])
        graph.start('roll_estimator', params_files=[config_path('roll_estimator.yaml')])
        probe = Probe(ros_context, executor)

        def until(what: str, predicate: Callable[[], bool], timeout_s: float) -> None:
            graph.check_alive()
            assert spin_until(executor, predicate, timeout_s), what

        until('a valid estimate', lambda: bool(probe.estimate) and
              probe.estimate[-1][2] > 0.5, 30.0)
        until('the drop service', probe.drop.service_is_ready, 10.0)
        future = probe.drop.call_async(Trigger.Request())
        until('the drop', future.done, 5.0)
        t_drop = probe.truth[-1][0]
        until('3 s after the drop', lambda: probe.truth[-1][0] > t_drop + 3e9, 10.0)
        truth = np.array(probe.truth)
        est = np.array([e for e in probe.estimate if t_drop < e[0] < probe.truth[-1][0]])
        true_at = np.interp(est[:, 0], truth[:, 0], truth[:, 1])
        assert np.degrees(np.max(truth[:, 1])) == pytest.approx(4.56, abs=0.05)
        assert np.all(est[:, 2] > 0.5)
        rms = math.degrees(float(np.sqrt(np.mean((est[:, 1] - true_at) ** 2))))
        assert rms < 0.05, f'estimate rms error {rms:.4f} deg'

        # Inject a fault: the left LVDT reads NaN.
        assert spin_until(executor, probe.rig_params.services_are_ready, 10.0)
        future = probe.rig_params.set_parameters([Parameter('fault_left.mode', value='nan')])
        until('the fault parameter', future.done, 5.0)
        assert future.result().results[0].successful
        t_fault = time.monotonic()
        until('the estimate flagged invalid', lambda: probe.estimate[-1][2] < 0.5, 5.0)
        assert time.monotonic() - t_fault < 2.0
        until('the fault on /diagnostics',
              lambda: probe.diag.get('lvdt_driver: left', (0, ''))[0] == 2 and
              'nan' in probe.diag['lvdt_driver: left'][1], 5.0)

        future = probe.rig_params.set_parameters([Parameter('fault_left.mode', value='none')])
        until('the fault cleared', future.done, 5.0)
        until('a valid estimate again', lambda: probe.estimate[-1][2] > 0.5, 10.0)
        graph.check_alive()
    assert probe.nonfinite == [], f'non-finite values published on {set(probe.nonfinite)}'
