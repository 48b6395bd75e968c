"""The hardware drivers as a ROS user starts them: ``ros2 run his_control <node>``.

A colcon workspace of the package (``install/setup.bash`` sourced, as on any ROS machine),
the real ros2cli from ``../shared/ros2-tools`` (``test/ros2_tools.py``; without it these tests
skip), and simulated devices beneath the drivers, in this process:

* ``motor_drive``, CANopen backend, over python-can's socketcand interface to a CAN hub on
  127.0.0.1 with a simulated CiA 402 drive on it: ``ros2 lifecycle set`` configures (the
  drive answers, stays disabled) and activates it (operation enabled); ``ros2 topic pub``
  streams speed commands, which reach the drive; the stream stops and the node's own command
  timeout brings the speed to 0; Ctrl-C (SIGINT to the process group, as a terminal sends)
  quick stops and disables the drive, and the node exits cleanly;
* ``roll_actuator`` and ``pressure_sensors`` on a simulated sysfs IIO device: the moment
  command reaches the DAC in volts by the calibration, the load cell and the two pressure
  transducers are published in SI units; Ctrl-C returns the DAC to 0 V.

Every wait is for an event (the drive's state, a file's value, a message), bounded only to
fail; all traffic stays on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, the hub on
127.0.0.1).
"""
from __future__ import annotations

import re
from importlib import metadata
from pathlib import Path
from typing import Callable, Iterator

import pytest

import ros2_tools
from ros2_tools import Cli, Run, lifecycle_set, wait_for

can = pytest.importorskip('can')

from his_control.io.canopen_drive import quiet_socketcand_client  # noqa: E402
from his_control.sim.can_hub import CanHub  # noqa: E402
from his_control.sim.cia402_drive import SimulatedCia402Drive  # noqa: E402
from his_control.sim.iio_device import (LOAD_CELL, PRESSURE_1, PRESSURE_2,  # noqa: E402
                                        ROLL_ACTUATOR, rig_device)

#: Bounds a failure only (a node start, a discovery, on a loaded machine).
WAIT_S = 90.0
#: One DAC step of the simulated +-10 V 16-bit DAC.
DAC_LSB_V = 20.0 / 65536
COUNTS_PER_REV = 4096.0


@pytest.fixture(scope='module')
def cli(workspace: Path) -> Iterator[Cli]:
    with ros2_tools.claimed_cli(workspace) as cli:
        yield cli


def publish(cli: Cli, log: Path, topic: str, type_name: str, values: str) -> Run:
    """``ros2 topic pub -r 50`` in the background (stopped by ``ctrl_c``)."""
    return Run(cli, log, 'topic', 'pub', '-r', '50', topic, type_name, values)


def echo_once(cli: Cli, topic: str, type_name: str) -> str:
    result = cli('topic', 'echo', '--no-daemon', '--once', '--qos-reliability', 'best_effort',
                 topic, type_name, timeout_s=WAIT_S)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def field(text: str, name: str) -> float:
    """The first number after ``name:`` in ``ros2 topic echo`` output (or after its '- ')."""
    m = re.search(rf'^{name}:[ \t]*(?:\n-[ \t]*)?([-+0-9.eE]+)$', text, re.MULTILINE)
    assert m, f'no {name} in\n{text}'
    return float(m.group(1))


def test_pkg_executables_lists_every_node(cli: Cli) -> None:
    dist = metadata.distribution('his_control')
    scripts = {ep.name for ep in dist.entry_points if ep.group == 'console_scripts'}
    result = cli('pkg', 'executables', 'his_control')
    assert result.returncode == 0, result.stdout + result.stderr
    listed = {line.split()[1] for line in result.stdout.splitlines() if line.strip()}
    assert listed == scripts
    assert {'motor_drive', 'roll_actuator', 'pressure_sensors', 'lvdt_driver'} <= listed


def test_motor_drive_over_can_by_ros2_run(cli: Cli, tmp_path: Path) -> None:
    quiet_socketcand_client()
    with CanHub() as hub:
        hub.start()
        bus = can.Bus(interface='socketcand', host='127.0.0.1', port=hub.port, channel='can0')
        drive = SimulatedCia402Drive(bus, 1, counts_per_rev=COUNTS_PER_REV).start()
        node = Run.node(
            cli, tmp_path / 'motor_drive.log', 'motor_drive',
            '-p', 'canopen.interface:=socketcand', '-p', f'canopen.port:={hub.port}',
            '-p', 'canopen.node_id:=1', '-p', f'canopen.counts_per_rev:={COUNTS_PER_REV}')
        pub: Run | None = None
        try:
            lifecycle_set(cli, '/motor_drive', 'configure')
            assert drive.state != 'operation_enabled'      # configured: answers, not enabled
            assert 'configured: CiA 402 drive, node 1 on socketcand' in node.text()
            lifecycle_set(cli, '/motor_drive', 'activate')
            wait_for(lambda: drive.state == 'operation_enabled', 'enabled', node)
            pub = publish(cli, tmp_path / 'pub.log', '/actuator/speed_cmd',
                          'sensor_msgs/msg/JointState',
                          "{header: 'auto', name: [his_motor], position: [0.0], "
                          "velocity: [10.0], effort: [0.0]}")
            wait_for(lambda: abs(drive.commanded_speed_rad_s() - 10.0) < 1e-3,
                     'the commanded 10 rad/s at the drive', node, pub)
            pub.ctrl_c()
            # No fresh command: the node's own timeout (0.1 s) brings the speed to 0, the
            # drive stays enabled.
            wait_for(lambda: drive.commanded_speed_rad_s() == 0.0, 'speed 0 on timeout', node)
            assert drive.state == 'operation_enabled'
            assert node.ctrl_c() == 0, node.text()
            # Its last frames (quick stop, disable) may still be on their way through the
            # hub. Disabled, not quick stop active: the drive's own heartbeat consumer would
            # only quick stop it, so this is the node's disable.
            wait_for(lambda: drive.state == 'switch_on_disabled',
                     f'disabled after Ctrl-C (the drive is {drive.state})')
        finally:
            if pub is not None:
                pub.kill()
            node.kill()
            drive.stop()
            bus.shutdown()


def test_roll_actuator_and_pressure_sensors_by_ros2_run(cli: Cli, tmp_path: Path) -> None:
    dev = rig_device(tmp_path / 'dev')
    load_v = dev.set_input_volts(LOAD_CELL, 0.3)              # 30 N*m at 100 N*m/V
    p1_v = dev.set_input_volts(PRESSURE_1, 2.0)               # 2e5 Pa at 1e5 Pa/V
    p2_v = dev.set_input_volts(PRESSURE_2, 1.0)
    roll = Run.node(cli, tmp_path / 'roll_actuator.log', 'roll_actuator',
                    '-p', f'dac.device_dir:={dev.dir}', '-p', f'load_cell.device_dir:={dev.dir}')
    # The simulated inputs stand still; a real transducer's noise moves its reading, so the
    # stuck check (no change for 2 s) is set beyond the test's length.
    sensors = Run.node(cli, tmp_path / 'pressure_sensors.log', 'pressure_sensors',
                       '-p', f'iio.device_dir:={dev.dir}', '-p', 'stuck_time_s:=3600.0')
    pub: Run | None = None
    try:
        p1 = echo_once(cli, '/his/pressure/p1', 'sensor_msgs/msg/FluidPressure')
        assert field(p1, 'fluid_pressure') == pytest.approx(p1_v * 1e5, abs=1e-6)
        assert "frame_id: ''" not in p1
        p2 = echo_once(cli, '/his/pressure/p2', 'sensor_msgs/msg/FluidPressure')
        assert field(p2, 'fluid_pressure') == pytest.approx(p2_v * 1e5, abs=1e-6)
        lifecycle_set(cli, '/roll_actuator', 'configure')
        lifecycle_set(cli, '/roll_actuator', 'activate')
        measured = echo_once(cli, '/disturbance/measured', 'sensor_msgs/msg/JointState')
        assert field(measured, 'effort') == pytest.approx(load_v * 100.0, abs=1e-6)
        pub = publish(cli, tmp_path / 'pub.log', '/disturbance/roll_moment',
                      'geometry_msgs/msg/WrenchStamped',
                      "{header: {stamp: now, frame_id: roll_actuator}, "
                      "wrench: {torque: {x: 20.0}}}")

        def dac_at(volts: float) -> Callable[[], bool]:
            return lambda: abs((dev.output_volts(ROLL_ACTUATOR) or 0.0) - volts) <= DAC_LSB_V
        wait_for(dac_at(0.2), 'the 20 N*m command at the DAC (0.2 V)', roll, pub)
        assert roll.ctrl_c() == 0, roll.text()
        assert dev.output_volts(ROLL_ACTUATOR) == pytest.approx(0.0, abs=DAC_LSB_V)
        assert sensors.ctrl_c() == 0, sensors.text()
    finally:
        if pub is not None:
            pub.kill()
        roll.kill()
        sensors.kill()
