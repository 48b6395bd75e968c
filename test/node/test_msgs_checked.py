"""The checked message conversion (his_control/ros/msgs.py): values of good messages, one
MessageError for every kind of malformed one, and the cheap refusal log."""
from __future__ import annotations

import math
from typing import Any

import pytest

pytest.importorskip('rclpy')

from geometry_msgs.msg import PointStamped, Vector3Stamped, WrenchStamped  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from his_control.core.errors import MessageError, SampleError  # noqa: E402
from his_control.ros.msgs import (RefusalLog, joint_state, joint_value,  # noqa: E402
                                  joint_values, joint_velocity, point_z, torque_x, vector_x)


def js(names: list[str], position: list[float], velocity: list[float],
       effort: list[float], frame: str = '') -> JointState:
    msg = JointState(name=names, position=position, velocity=velocity, effort=effort)
    msg.header.frame_id = frame
    return msg


def test_good_joint_states() -> None:
    msg = joint_state(5, ['his_motor', 'his_piston'], [1.0, 0.002], [30.0, 0.01], [0.0, 3.5])
    assert joint_velocity(msg, 'his_motor') == 30.0
    assert joint_value(msg, 'his_piston', 'position') == 0.002
    assert joint_values(msg, ('his_piston', 'his_motor'), 'effort') == [3.5, 0.0]
    # JointState may leave a field it does not fill empty
    assert joint_value(js(['his_motor'], [], [7.0], []), 'his_motor', 'velocity') == 7.0
    est = js(['roll', 'estimate_valid', 'x1'], [0.1, 1.0, 0.1], [], [], 'base_link')
    assert joint_values(est, ('estimate_valid', 'x1'), 'position', 'base_link') == [1.0, 0.1]
    est.header.frame_id = ''              # a bridge that sets no frame
    assert joint_value(est, 'x1', 'position', 'base_link') == 0.1


@pytest.mark.parametrize('msg, words', [
    (js(['motor'], [0.0], [200.0], [0.0]), "no joint 'his_motor'"),        # issue 13: killed
    (js([], [], [200.0], []), 'no joint names'),                            # sim_rig
    (js(['his_motor', 'his_motor'], [0.0, 0.0], [1.0, 2.0], [0.0, 0.0]), 'repeated'),
    (js(['his_motor'], [0.0], [], [0.0]), r'0 velocity value\(s\) for 1 joint'),
    (js(['his_motor'], [0.0], [1.0, 2.0], [0.0]), r'2 velocity value\(s\) for 1 joint'),
    (js(['his_motor', 'x'], [0.0], [1.0, 2.0], []), r'1 position value\(s\) for 2 joint'),
    (js(['his_motor'], [0.0], [math.nan], [0.0]), 'non-finite value in velocity'),
    (js(['his_motor'], [math.inf], [1.0], [0.0]), 'non-finite value in position'),
    (js(['his_motor'], [0.0], [1.0], [-math.inf]), 'non-finite value in effort'),
])
def test_malformed_joint_states(msg: JointState, words: str) -> None:
    with pytest.raises(MessageError, match=words):
        joint_velocity(msg, 'his_motor')


def test_wrong_frame() -> None:
    est = js(['estimate_valid'], [1.0], [], [], 'odom')
    with pytest.raises(MessageError, match="frame 'odom', expected 'base_link'"):
        joint_value(est, 'estimate_valid', 'position', 'base_link')


@pytest.mark.parametrize('make, read', [
    (lambda: Vector3Stamped(), vector_x),
    (lambda: PointStamped(), point_z),
    (lambda: WrenchStamped(), torque_x),
])
def test_stamped_vectors(make: Any, read: Any) -> None:
    msg = make()
    part = getattr(msg, 'vector', None) or getattr(msg, 'point', None) or msg.wrench.torque
    part.x, part.z = 1.5, 2.5
    assert read(msg) == (2.5 if read is point_z else 1.5)
    msg.header.frame_id = 'lvdt_left'
    assert read(msg, 'lvdt_left') == read(msg)
    with pytest.raises(MessageError, match='frame'):
        read(msg, 'lvdt_right')
    part.y = math.nan
    with pytest.raises(MessageError, match='non-finite'):
        read(msg)


def test_torque_checks_the_force_too() -> None:
    msg = WrenchStamped()
    msg.wrench.force.y = math.inf
    with pytest.raises(MessageError, match='wrench'):
        torque_x(msg)


class _Logger:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def warning(self, text: str) -> None:
        self.lines.append(text)


def test_refusal_log_counts_and_throttles() -> None:
    logger = _Logger()
    log = RefusalLog(logger, period_s=3600.0)
    for _ in range(1000):
        log.note('speed command', MessageError('no joint names'))
    log.note('speed command', SampleError('stale: 0.2 s old'))
    assert (log.malformed, log.refused) == (1000, 1)
    assert logger.lines == ['speed command ignored: no joint names']    # once per period
    assert log.take_last() == 'speed command ignored: stale: 0.2 s old'
    assert log.take_last() == ''
