"""CanopenDrive against SimulatedCia402Drive on python-can's in-process virtual bus: open and
identity, the state machine walk, units both ways, quick stop and disable, and every fault
(wrong node, no bus, mute, PDOs stopped, heartbeat stopped, an injected drive fault and its
reset). Every wait is on an event (a state reached, a problem reported) with a timeout that
only bounds a failure."""
from __future__ import annotations

import math
import socket
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import replace

import can
import pytest

from his_control.core.errors import ConfigError, SampleError
from his_control.io.canopen_drive import (CanopenDrive, CanopenDriveConfig,
                                          quiet_socketcand_client)
from his_control.io.drive import DriveError, DriveFeedback
from his_control.sim.can_hub import CanHub
from his_control.sim.cia402_drive import SimDriveIdentity, SimulatedCia402Drive

NODE = 4
#: Bounds a failure only; every wait returns as soon as its event happens.
WAIT_S = 5.0


def now() -> int:
    return time.monotonic_ns()


def make_config(channel: str, **overrides: object) -> CanopenDriveConfig:
    values: dict[str, object] = dict(
        interface='virtual', channel=channel, node_id=NODE, counts_per_rev=10000.0,
        heartbeat_period_ms=50, heartbeat_timeout_s=0.5, tpdo_period_ms=20,
        pdo_timeout_s=0.5, sdo_timeout_s=0.5,
        # The host's heartbeat at the drive (both in this process): long, so that a stall of
        # a loaded test process is no fault (test_drive_heartbeat tests the short default).
        host_heartbeat_timeout_ms=2000)
    values.update(overrides)
    return CanopenDriveConfig.from_mapping(values)


def poll_until(drive: CanopenDrive, predicate: Callable[[DriveFeedback], bool],
               timeout_s: float = WAIT_S) -> DriveFeedback:
    """Poll (as the node would, on its clock) until the feedback satisfies predicate."""
    deadline = time.monotonic() + timeout_s
    while True:
        feedback = drive.poll(now())
        if predicate(feedback):
            return feedback
        if time.monotonic() > deadline:
            raise AssertionError(f'not reached within {timeout_s} s: last {feedback}')
        time.sleep(0.01)


def has_problem(text: str) -> Callable[[DriveFeedback], bool]:
    return lambda fb: any(text in p for p in fb.problems)


class Rig:
    """A simulated drive and the backend on one virtual channel."""

    def __init__(self, identity: SimDriveIdentity = SimDriveIdentity(),
                 velocity_units_per_rad_s: float | None = None, **overrides: object) -> None:
        self.channel = f'drive-{uuid.uuid4().hex}'
        self.sim = SimulatedCia402Drive(
            can.Bus(interface='virtual', channel=self.channel), NODE, counts_per_rev=10000.0,
            velocity_units_per_rad_s=velocity_units_per_rad_s, identity=identity).start()
        if velocity_units_per_rad_s is not None:
            overrides['velocity_units_per_rad_s'] = velocity_units_per_rad_s
        self.config = make_config(self.channel, **overrides)
        self.drive = CanopenDrive(self.config)

    def open_and_enable(self) -> None:
        self.drive.open(now())
        self.drive.enable(now(), WAIT_S)

    def close(self) -> None:
        self.drive.close()
        self.sim.stop()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.close()


def test_open_reads_identity_and_configures_the_drive() -> None:
    r = Rig(identity=SimDriveIdentity(vendor_id=0x1234ABCD, product_code=0x51,
                                      revision=0x00020003, serial=42))
    try:
        identity = r.drive.open(now())
        assert identity.values['vendor_id'] == '0x1234ABCD'
        assert identity.values['product_code'] == '0x00000051'
        assert identity.values['serial'] == '0x0000002A'
        assert 'node 4' in identity.description
        assert r.drive.open(now()) is identity          # open twice: the same drive
        assert r.sim.mode_of_operation == 3               # profile velocity, checked in 0x6061
        assert r.sim.nmt_state == 'OPERATIONAL'
        fb = poll_until(r.drive, lambda fb: not fb.problems)
        assert fb.state == 'switch_on_disabled' and not fb.enabled
    finally:
        r.close()


def test_identity_mismatch_is_refused() -> None:
    r = Rig(identity=SimDriveIdentity(vendor_id=0x99), vendor_id=0x1234)
    try:
        with pytest.raises(DriveError, match='vendor_id 0x00000099, expected 0x00001234'):
            r.drive.open(now())
        assert not r.drive.is_open
    finally:
        r.close()


def test_enable_walks_to_operation_enabled_with_target_zero(rig: Rig) -> None:
    rig.open_and_enable()
    assert rig.sim.state == 'operation_enabled'
    assert rig.sim.target_velocity_units == 0
    assert rig.sim.controlword == 0x0F
    fb = poll_until(rig.drive, lambda fb: fb.enabled)
    assert fb.state == 'operation_enabled'
    rig.drive.enable(now(), WAIT_S)                      # already enabled: returns at once


def test_set_velocity_arrives_in_rad_s_with_the_unit_conversion() -> None:
    per_rad_s = 60.0 / (2.0 * math.pi) * 10.0           # a drive in 0.1 rpm
    r = Rig(velocity_units_per_rad_s=per_rad_s)
    try:
        r.open_and_enable()
        r.drive.set_velocity(10.0, now())
        assert r.sim.wait_until(lambda s: s.target_velocity_units == 955, WAIT_S)
        assert r.sim.commanded_speed_rad_s() == pytest.approx(10.0, abs=0.5 / per_rad_s)
        r.drive.set_velocity(-2.5, now())
        assert r.sim.wait_until(lambda s: s.target_velocity_units == -239, WAIT_S)
        r.drive.set_velocity(1e12, now())                 # saturates to int32
        assert r.sim.wait_until(lambda s: s.target_velocity_units == 2 ** 31 - 1, WAIT_S)
        with pytest.raises(SampleError):
            r.drive.set_velocity(math.nan, now())
    finally:
        r.close()


def test_feedback_comes_back_in_si(rig: Rig) -> None:
    rig.open_and_enable()
    rig.sim.set_feedback(position_rad=3.0, velocity_rad_s=-7.5, current_a=2.5, torque_nm=0.4)
    fb = poll_until(rig.drive, lambda fb: abs(fb.velocity_rad_s + 7.5) < 1e-3)
    assert fb.position_rad == pytest.approx(3.0, abs=2 * math.pi / 10000)
    assert fb.velocity_rad_s == pytest.approx(-7.5, abs=2 * math.pi / 10000)
    # Per mille of the rated 10 A and 2 Nm in the EDS (0x6075, 0x6076).
    assert fb.current_a == pytest.approx(2.5, abs=0.01)
    assert fb.torque_nm == pytest.approx(0.4, abs=0.002)
    assert fb.state == 'operation_enabled'
    assert fb.stamp_ns <= now()


def test_quick_stop_then_disable(rig: Rig) -> None:
    rig.open_and_enable()
    rig.drive.set_velocity(5.0, now())
    assert rig.sim.wait_until(lambda s: s.commanded_speed_rad_s() > 4.9, WAIT_S)
    rig.drive.quick_stop(now())
    assert rig.sim.wait_until(lambda s: s.state == 'quick_stop_active', WAIT_S)
    assert rig.sim.commanded_speed_rad_s() == 0.0
    assert poll_until(rig.drive, lambda fb: fb.state == 'quick_stop_active').enabled is False
    rig.drive.enable(now(), WAIT_S)                      # back through switch on disabled
    assert rig.sim.state == 'operation_enabled' and rig.sim.target_velocity_units == 0
    rig.drive.disable(now())
    assert rig.sim.wait_until(lambda s: s.state == 'switch_on_disabled', WAIT_S)
    poll_until(rig.drive, lambda fb: fb.state == 'switch_on_disabled')


def test_wrong_node_id_is_refused_at_open_within_the_sdo_timeout(rig: Rig) -> None:
    drive = CanopenDrive(replace(rig.config, node_id=NODE + 1))
    start = time.monotonic()
    with pytest.raises(DriveError, match='node 5 does not answer'):
        drive.open(now())
    assert time.monotonic() - start < 3.0
    assert not drive.is_open
    with pytest.raises(DriveError, match='not open'):
        drive.poll(now())
    drive.close()


def test_no_bus_is_refused_at_open() -> None:
    with socket.socket() as probe:                        # a port nobody listens on
        probe.bind(('127.0.0.1', 0))
        port = probe.getsockname()[1]
    drive = CanopenDrive(make_config('can0', interface='socketcand', port=port))
    start = time.monotonic()
    with pytest.raises(DriveError, match='no socketcand server'):
        drive.open(now())
    assert time.monotonic() - start < 3.0
    with pytest.raises(DriveError, match='cannot be opened'):
        CanopenDrive(make_config('can0', interface='no_such_interface')).open(now())


def test_mute_mid_run_is_heartbeat_lost_and_recovers() -> None:
    # The host's supervision of a mute drive alone: the drive's of the host is off here (it
    # would quick-stop the motor, and enable() would be needed after; see
    # test_drive_heartbeat.py).
    rig = Rig(host_heartbeat_timeout_ms=0)
    try:
        rig.open_and_enable()
        poll_until(rig.drive, lambda fb: fb.enabled)
        rig.sim.inject('mute')
        fb = poll_until(rig.drive, has_problem('heartbeat lost'))
        assert not fb.enabled
        poll_until(rig.drive, has_problem('PDO overdue'))
        rig.sim.clear()
        assert poll_until(rig.drive, lambda fb: not fb.problems).enabled
    finally:
        rig.close()


def test_heartbeat_stop_alone(rig: Rig) -> None:
    rig.drive.open(now())
    rig.sim.inject('heartbeat_stop')
    fb = poll_until(rig.drive, has_problem('heartbeat lost'))
    assert not any('PDO' in p for p in fb.problems)


def test_pdo_stop_is_pdo_overdue(rig: Rig) -> None:
    rig.open_and_enable()
    rig.sim.inject('pdo_stop')
    fb = poll_until(rig.drive, has_problem('PDO overdue: TPDO1'))
    assert not any('heartbeat' in p for p in fb.problems)
    rig.sim.clear()
    poll_until(rig.drive, lambda fb: not fb.problems)


def test_injected_fault_emcy_reset_and_re_enable(rig: Rig) -> None:
    rig.open_and_enable()
    rig.sim.inject('fault', code=0x2310)
    fb = poll_until(rig.drive, lambda fb: fb.state == 'fault' and has_problem('0x2310')(fb))
    assert any('EMCY 0x2310 (Current)' in p for p in fb.problems)
    assert rig.sim.commanded_speed_rad_s() == 0.0
    with pytest.raises(DriveError, match='fault_reset first'):
        rig.drive.enable(now(), 1.0)
    # The cause is still there: the reset fails, with the EMCY in the reason.
    with pytest.raises(DriveError, match='still in fault.*0x2310'):
        rig.drive.fault_reset(now(), 0.5)
    rig.sim.clear()
    rig.drive.fault_reset(now(), WAIT_S)
    fb = poll_until(rig.drive, lambda fb: fb.state == 'switch_on_disabled')
    assert not has_problem('EMCY')(fb)
    rig.drive.enable(now(), WAIT_S)
    rig.drive.set_velocity(1.0, now())
    assert rig.sim.wait_until(lambda s: s.commanded_speed_rad_s() > 0.99, WAIT_S)
    poll_until(rig.drive, lambda fb: fb.enabled)


def test_close_is_safe_twice_and_disables(rig: Rig) -> None:
    rig.open_and_enable()
    rig.drive.close()
    assert rig.sim.wait_until(lambda s: s.state == 'switch_on_disabled', WAIT_S)
    rig.drive.close()
    with pytest.raises(DriveError, match='not open'):
        rig.drive.set_velocity(1.0, now())


def test_the_last_frames_over_socketcand_arrive_though_tpdos_keep_coming() -> None:
    """Over TCP (socketcand) a socket closed with unread data sends RST, and the server's
    kernel drops what it had not yet read: the disable at close was lost (a ros2 run Ctrl-C
    left the drive to its own heartbeat consumer, in quick stop active). The drive's TPDOs
    every 5 ms make sure data is arriving when the backend closes."""
    quiet_socketcand_client()
    with CanHub() as hub:
        hub.start()
        sim = SimulatedCia402Drive(
            can.Bus(interface='socketcand', host='127.0.0.1', port=hub.port, channel='can0'),
            NODE, counts_per_rev=10000.0).start()
        try:
            for attempt in range(10):
                drive = CanopenDrive(make_config('can0', interface='socketcand',
                                                 port=hub.port, tpdo_period_ms=5))
                drive.open(now())
                drive.enable(now(), WAIT_S)
                drive.set_velocity(5.0, now())
                assert sim.wait_until(lambda s: s.commanded_speed_rad_s() > 4.9, WAIT_S)
                drive.quick_stop(now())
                drive.disable(now())
                drive.close()
                assert sim.wait_until(lambda s: s.state == 'switch_on_disabled', WAIT_S), \
                    f'attempt {attempt}: {sim.state}'
        finally:
            sim.stop()


def test_configuration_is_checked() -> None:
    with pytest.raises(ConfigError, match='unknown parameter'):
        CanopenDriveConfig.from_mapping({'node': 3})
    with pytest.raises(ConfigError, match='node_id'):
        CanopenDriveConfig(node_id=0)
    with pytest.raises(ConfigError, match='heartbeat_timeout_s'):
        CanopenDriveConfig(heartbeat_period_ms=500, heartbeat_timeout_s=0.2)
    with pytest.raises(ConfigError, match='counts_per_rev'):
        CanopenDriveConfig.from_mapping({'counts_per_rev': 'many'})
    with pytest.raises(ConfigError, match='node_id'):
        CanopenDriveConfig.from_mapping({'node_id': 2.5})
    drive = CanopenDrive(CanopenDriveConfig(interface='virtual', eds_path='/nonexistent.eds'))
    with pytest.raises(ConfigError, match='eds_path'):
        drive.open(now())
