"""Every node says how it is on /diagnostics once a second, also in sim time with no /clock.

A node started with ``use_sim_time`` before the clock source (or after it died) used to go
silent: its diagnostics timer ran on the node clock, which stands still at zero. The
timers run on the steady clock now; what they report (rates, ages) stays on the node clock.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from his_control.ros.fvi_sweep import FviSweepNode  # noqa: E402
from his_control.ros.lqr_controller import LqrControllerNode  # noqa: E402
from his_control.ros.motor_drive import MotorDriveNode  # noqa: E402
from his_control.ros.lvdt_driver import LvdtDriverNode  # noqa: E402
from his_control.ros.mcap_recorder import McapRecorderNode  # noqa: E402
from his_control.ros.msgs import STATE_QOS  # noqa: E402
from his_control.ros.pressure_sensors import PressureSensorsNode  # noqa: E402
from his_control.ros.roll_actuator import RollActuatorNode  # noqa: E402
from his_control.ros.roll_estimator import RollEstimatorNode  # noqa: E402


def test_every_node_reports_in_sim_time_without_a_clock(ros_context: Any, executor: Any,
                                                        tmp_path: Path) -> None:
    sim = Parameter('use_sim_time', value=True)
    nodes = {
        'lvdt_driver: sensor': LvdtDriverNode(context=ros_context, parameter_overrides=[
            sim, Parameter('side', value='left')]),
        'roll_estimator: estimate': RollEstimatorNode(context=ros_context,
                                                      parameter_overrides=[sim]),
        'lqr_controller: controller': LqrControllerNode(context=ros_context,
                                                        parameter_overrides=[sim]),
        'motor_drive: drive': MotorDriveNode(context=ros_context, parameter_overrides=[sim]),
        'fvi_sweep: sweep': FviSweepNode(context=ros_context, parameter_overrides=[
            sim, Parameter('output_dir', value=str(tmp_path / 'fvi'))]),
        'mcap_recorder: bag': McapRecorderNode(context=ros_context, parameter_overrides=[
            sim, Parameter('output', value=str(tmp_path / 'bag')),
            Parameter('topics', value='/diagnostics')]),
        'pressure_sensors: p1': PressureSensorsNode(context=ros_context,
                                                    parameter_overrides=[sim]),
        'roll_actuator: actuator': RollActuatorNode(context=ros_context,
                                                    parameter_overrides=[sim]),
    }
    for node in nodes.values():
        executor.add_node(node)
    heard: dict[str, int] = {}
    levels: dict[str, int] = {}
    # The rate checks ('<node>: <task>', diagnostic_updater's frequency status) report too:
    # without a clock no time has passed, so no rate is judged and none is an error.
    rates = ('lvdt_driver: sample rate', 'roll_estimator: update rate',
             'lqr_controller: command rate')
    probe = rclpy.create_node('diag_probe', context=ros_context)
    executor.add_node(probe)

    def on_diag(msg: DiagnosticArray) -> None:
        for s in msg.status:
            heard[s.name] = heard.get(s.name, 0) + 1
            levels[s.name] = s.level[0] if isinstance(s.level, bytes) else int(s.level)
    probe.create_subscription(DiagnosticArray, '/diagnostics', on_diag, STATE_QOS)
    # Two reports each: the timer keeps running, not one message at start-up.
    assert spin_until(executor, lambda: all(heard.get(n, 0) >= 2 for n in (*nodes, *rates)),
                      20.0), heard
    assert all(levels[n] == 0 for n in rates), levels
    for node in nodes.values():
        assert node.get_clock().now().nanoseconds == 0     # no clock came: still silent before
