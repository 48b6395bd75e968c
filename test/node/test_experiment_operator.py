"""his_experiment's recording node reads the loop's topics through the checked conversion: a
malformed message is counted and skipped (issue 13: it raised IndexError in the callback and
ended the job)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from sensor_msgs.msg import JointState  # noqa: E402

from his_control.orchestration.experiment import Operator  # noqa: E402
from his_control.orchestration.graph import Graph  # noqa: E402
from his_control.ros.msgs import STREAM_QOS, joint_state  # noqa: E402

TRUTH = ['roll', 'his_piston', 'his_motor', 'roll_actuator', 'lvdt_left', 'lvdt_right', 'drop']


def test_malformed_loop_messages_are_skipped(ros_context: Any, tmp_path: Path) -> None:
    op = Operator(ros_context, Graph(ros_context.get_domain_id(), tmp_path / 'logs'))
    pub = rclpy.create_node('pub', context=ros_context)
    op.executor.add_node(pub)
    try:
        truth = pub.create_publisher(JointState, 'sim/truth', STREAM_QOS)
        cmd = pub.create_publisher(JointState, 'actuator/speed_cmd', STREAM_QOS)
        est = pub.create_publisher(JointState, 'roll/estimate', STREAM_QOS)
        assert spin_until(op.executor, lambda: all(
            p.get_subscription_count() > 0 for p in (truth, cmd, est)), 10.0)
        truth.publish(joint_state(5, ['roll'], [0.1], [0.0], [0.0]))         # too few joints
        cmd.publish(joint_state(6, [], [], [], []))                          # empty
        est.publish(joint_state(7, ['roll', 'estimate_valid'], [math.nan, 1.0], [0.0, 0.0],
                                [0.0, 0.0]))
        truth.publish(joint_state(8, TRUTH, [0.1, 0.002, 3.0, 0.0, 0.0, 0.0, 1.0],
                                  [0.0, 0.0, 30.0, 0.0, 0.0, 0.0, 0.0], [0.0] * 7))
        cmd.publish(joint_state(9, ['his_motor'], [0.0], [12.0], [0.0]))
        assert spin_until(op.executor, lambda: op.rec.truth and op.rec.command, 10.0)
        spin_until(op.executor, lambda: op.refusals.malformed >= 3, 5.0)
        assert op.refusals.malformed == 3
        assert op.rec.truth == [(8, 0.1, 0.002, 30.0, 1.0)]
        assert op.rec.command == [(9, 12.0)] and op.rec.estimate == []
    finally:
        op.executor.remove_node(pub)
        pub.destroy_node()
        op.close()
