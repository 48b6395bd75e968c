"""sim_rig with its devices: the drive backend and the IIO readers of the hardware drivers talk
to the simulated devices beneath it (CAN hub on 127.0.0.1, IIO folder), no sensor topic.

The rig runs in real time in this process; the test drives it as ``motor_drive`` and the LVDT
drivers would, with the same classes (:class:`CanopenDrive`, :class:`IioReader`).
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable

import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('canopen')

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from his_control.core.errors import ConfigError  # noqa: E402
from his_control.io.canopen_drive import CanopenDrive, CanopenDriveConfig  # noqa: E402
from his_control.io.iio import IioReader  # noqa: E402
from his_control.ros.sim_rig import SimRigNode  # noqa: E402
from his_control.sim.iio_device import (LOAD_CELL, LVDT_LEFT, LVDT_RIGHT,  # noqa: E402
                                        PRESSURE_1, ROLL_ACTUATOR)
from his_control.io.iio_out import IioDacWriter  # noqa: E402

DEEP = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
TRUTH = ('roll', 'his_piston', 'his_motor', 'roll_actuator', 'lvdt_left', 'lvdt_right', 'drop')


def rig_node(ctx: Any, executor: Any, folder: Path, **overrides: Any) -> SimRigNode:
    params = {'devices.enabled': True, 'devices.iio_dir': str(folder), **overrides}
    node = SimRigNode(context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()])
    executor.add_node(node)
    return node


def truth_of(msg: JointState, joint: str, field: str) -> float:
    return float(getattr(msg, field)[TRUTH.index(joint)])


def test_the_drive_and_the_sensors_are_devices_not_topics(ros_context: Any, executor: Any,
                                                          tmp_path: Path) -> None:
    rig = rig_node(ros_context, executor, tmp_path / 'iio')
    probe = rclpy.create_node('probe', context=ros_context)
    executor.add_node(probe)
    truth: list[JointState] = []
    probe.create_subscription(JointState, 'sim/truth', truth.append, DEEP)
    assert rig.devices is not None
    # No sensor or actuator topic from the rig: the drivers publish those.
    assert spin_until(executor, lambda: len(truth) > 5, 10.0)
    topics = dict(probe.get_topic_names_and_types())
    for topic in ('/lvdt/left/raw', '/actuator/state', '/his/pressure/p1'):
        assert topic not in topics or not probe.get_publishers_info_by_topic(topic)
    assert not probe.get_subscriptions_info_by_topic('/actuator/speed_cmd')

    drive = CanopenDrive(CanopenDriveConfig(interface='socketcand', host='127.0.0.1',
                                            port=rig.devices.port, channel='can0'))
    ident = drive.open(time.monotonic_ns())
    try:
        assert ident.description
        drive.enable(time.monotonic_ns(), 5.0)
        assert rig.devices.drive.state == 'operation_enabled'

        def until(what: str, predicate: Callable[[], bool], timeout_s: float = 20.0) -> None:
            def polled() -> bool:
                drive.poll(time.monotonic_ns())
                return predicate()
            assert spin_until(executor, polled, timeout_s), what

        # A speed command over CAN drives the rig's motor (first order, 10 ms).
        drive.set_velocity(40.0, time.monotonic_ns())
        until('the motor at 40 rad/s', lambda: bool(truth) and
              abs(truth_of(truth[-1], 'his_motor', 'velocity') - 40.0) < 0.5)
        # ... and the drive's feedback (TPDOs, sent each sample) is the rig's motor state.
        until('feedback at 40 rad/s',
              lambda: abs(drive.poll(time.monotonic_ns()).velocity_rad_s - 40.0) < 0.5)
        assert drive.poll(time.monotonic_ns()).problems == ()
        drive.set_velocity(0.0, time.monotonic_ns())
        until('the motor stopped', lambda: abs(truth_of(truth[-1], 'his_motor',
                                                        'velocity')) < 1e-6 and
              abs(drive.poll(time.monotonic_ns()).velocity_rad_s) < 1e-3)
        # At rest the drive's position is the rig's motor angle, to the encoder's count.
        angle = truth_of(truth[-1], 'his_motor', 'position')
        assert abs(angle) > 1.0                        # it did turn
        until('the position fed back', lambda: abs(
            drive.poll(time.monotonic_ns()).position_rad - angle) < 2 * math.pi / 4096)

        # The LVDTs on the IIO ADC: volts = 100 V/m x the true displacement (+ 0.01 V noise),
        # against the rig's last samples (the roll still rings after the piston moved).
        dev = rig.devices.params.device_dir
        for k, joint in ((LVDT_LEFT, 'lvdt_left'), (LVDT_RIGHT, 'lvdt_right')):
            volts = IioReader(dev, k).read_volts()
            n = len(truth)          # the sample read is at most one the probe has not heard
            assert spin_until(executor, lambda: len(truth) > n + 1, 5.0)
            recent = [100.0 * truth_of(m, joint, 'position') for m in truth[-40:]]
            assert min(recent) - 0.06 < volts < max(recent) + 0.06, (joint, volts, recent)
        # The pressures: the precharge, 200 kPa at 1e5 Pa/V.
        assert IioReader(dev, PRESSURE_1).read_volts() == pytest.approx(2.0, abs=0.05)
        # The roll actuator: 1.5 V on its DAC is a 150 N*m moment, on the load cell too.
        dac = IioDacWriter(dev, ROLL_ACTUATOR)
        dac.write_volts(1.5)
        until('the roll actuator moment', lambda: abs(truth_of(
            truth[-1], 'roll_actuator', 'effort') - 150.0) < 0.1)
        assert spin_until(executor, lambda: abs(
            IioReader(dev, LOAD_CELL).read_volts() - 1.5) < 0.01, 5.0)
        dac.write_volts(0.0)

        # The sensor faults of the simulated LVDT reach the ADC as a converter shows them: a
        # dropout is a missing channel, NaN an unreadable value; the reader refuses both.
        rig.set_parameters([Parameter('fault_left.mode', value='dropout')])
        assert spin_until(executor, lambda: not (dev / f'in_voltage{LVDT_LEFT}_raw').exists(),
                          5.0)
        rig.set_parameters([Parameter('fault_left.mode', value='nan')])
        assert spin_until(executor, lambda: (dev / f'in_voltage{LVDT_LEFT}_raw').exists()
                          and 'garbage' in (dev / f'in_voltage{LVDT_LEFT}_raw').read_text(),
                          5.0)
        reader = IioReader(dev, LVDT_LEFT)
        with pytest.raises(Exception):
            reader.read_volts()
        rig.set_parameters([Parameter('fault_left.mode', value='none')])
        assert spin_until(executor, lambda: _reads(reader), 5.0)
    finally:
        drive.close()


def _reads(reader: IioReader) -> bool:
    try:
        reader.read_volts()
        return True
    except Exception:
        return False


def test_devices_need_a_folder(ros_context: Any) -> None:
    with pytest.raises(ConfigError, match='iio_dir'):
        SimRigNode(context=ros_context, parameter_overrides=[
            Parameter('devices.enabled', value=True)])
