"""The drive supervises the host (CiA 301 heartbeat consumer): CanopenDrive sends its own
heartbeat and sets the drive's 0x1016:01 and 0x6007 at open; SimulatedCia402Drive stops the
motor by itself when that heartbeat goes: a host whose heartbeat stops, a host process killed
(SIGKILL, over the CAN hub as two processes), the drive off the bus (mute), the bus cut. Then
EMCY 0x8130, the 0x6007 reaction (quick stop, or fault), and the way back (the heartbeat back
plus the enable walk, or a fault reset). With the consumer off (timeout 0) the motor keeps
running: the documented unsafe choice. Waits are on events; a timeout bounds a failure, except
where a test must see that something does not happen within a stated time."""
from __future__ import annotations

import subprocess
import sys
import textwrap
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest
from canopen.sdo import SdoAbortedError

from his_control.core.errors import ConfigError
from his_control.io import cia402
from his_control.io.canopen_drive import CanopenDrive, CanopenDriveConfig
from his_control.io.drive import DriveError, DriveFeedback
from his_control.resources import config_path
from his_control.sim.can_hub import CanHub
from his_control.sim.cia402_drive import SimulatedCia402Drive

NODE = 4
#: Bounds a failure only.
WAIT_S = 5.0
#: The defaults: the host's heartbeat every 100 ms, the drive's consumer time 300 ms.
PERIOD_S = CanopenDriveConfig().host_heartbeat_period_ms / 1000.0
CONSUMER_S = CanopenDriveConfig().host_heartbeat_timeout_ms / 1000.0
#: Host silence to the motor stopped may exceed the consumer time by this (the drive's timer,
#: a loaded test machine); it is never less than the consumer time minus one period.
MARGIN_S = 0.5


def now() -> int:
    return time.monotonic_ns()


def stopped(sim: SimulatedCia402Drive) -> bool:
    return sim.commanded_speed_rad_s() == 0.0


def poll_until(drive: CanopenDrive, predicate: Callable[[DriveFeedback], bool],
               timeout_s: float = WAIT_S) -> DriveFeedback:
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


def time_to_stop(sim: SimulatedCia402Drive, silence: Callable[[], None]) -> float:
    """Seconds from ``silence()`` (the host going quiet) to the drive's motor command at 0."""
    assert sim.commanded_speed_rad_s() != 0.0
    start = time.monotonic()
    silence()
    assert sim.wait_until(stopped, CONSUMER_S + WAIT_S), sim.state
    return time.monotonic() - start


def assert_within_the_consumer_time(elapsed: float) -> None:
    assert CONSUMER_S - PERIOD_S - 0.05 <= elapsed <= CONSUMER_S + MARGIN_S, elapsed


class Rig:
    """A simulated drive and the host on one virtual channel (python-can, in-process)."""

    def __init__(self, **overrides: object) -> None:
        self.channel = f'hb-{uuid.uuid4().hex}'
        self.sim = SimulatedCia402Drive(can.Bus(interface='virtual', channel=self.channel),
                                        NODE, counts_per_rev=10000.0).start()
        self.config = self.host_config(**overrides)
        self.drive = CanopenDrive(self.config)

    def host_config(self, **overrides: object) -> CanopenDriveConfig:
        values: dict[str, object] = dict(
            interface='virtual', channel=self.channel, node_id=NODE, counts_per_rev=10000.0,
            heartbeat_period_ms=50, heartbeat_timeout_s=2.0, tpdo_period_ms=20,
            pdo_timeout_s=2.0, sdo_timeout_s=0.5)
        values.update(overrides)
        return CanopenDriveConfig.from_mapping(values)

    def running(self, speed: float = 5.0) -> None:
        self.drive.open(now())
        self.drive.enable(now(), WAIT_S)
        self.drive.set_velocity(speed, now())
        assert self.sim.wait_until(lambda s: abs(s.commanded_speed_rad_s() - speed) < 1e-3,
                                   WAIT_S)

    def close(self) -> None:
        self.drive.close()
        self.sim.stop()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.close()


def test_open_sets_the_consumer_and_quick_stop_on_abort(rig: Rig) -> None:
    assert rig.sim.consumer == (0, 0.0)
    assert rig.sim.read_object(cia402.ABORT_CONNECTION_OPTION, signed=True) == 1   # EDS
    rig.drive.open(now())
    assert rig.sim.consumer == (127, CONSUMER_S)
    assert rig.sim.read_object(cia402.CONSUMER_HEARTBEAT, 1) == 127 << 16 | 300
    assert rig.sim.read_object(cia402.ABORT_CONNECTION_OPTION, signed=True) == 3
    assert rig.drive.host_heartbeat is not None and rig.drive.host_heartbeat.running
    # The host's heartbeat comes and keeps the drive content: no error within 3 timeouts.
    assert not rig.sim.wait_until(lambda s: s.heartbeat_errors > 0, 3 * CONSUMER_S)
    assert rig.drive.host_heartbeat.sent >= 3 and rig.drive.host_heartbeat.errors == 0


def test_host_heartbeat_stopped_quick_stops_the_motor_with_emcy(rig: Rig) -> None:
    rig.running(5.0)
    heartbeat = rig.drive.host_heartbeat
    assert heartbeat is not None
    assert_within_the_consumer_time(time_to_stop(rig.sim, heartbeat.stop))
    assert rig.sim.state == 'quick_stop_active' and rig.sim.heartbeat_errors == 1
    assert rig.sim.host_heartbeat_lost
    assert cia402.EMCY_HEARTBEAT_ERROR in rig.sim.emcy_sent
    fb = poll_until(rig.drive, has_problem('EMCY 0x8130'))
    assert fb.state == 'quick_stop_active' and not fb.enabled
    # The host, still alive, goes on commanding (controlword enable operation): the drive
    # does not go back to operation enabled by that.
    count = rig.sim.rpdo_count
    rig.drive.set_velocity(5.0, now())
    assert rig.sim.wait_until(lambda s: s.rpdo_count > count, WAIT_S)
    assert rig.sim.state == 'quick_stop_active' and stopped(rig.sim)


def _killed_host_script(port: int) -> str:
    return textwrap.dedent(f'''
        import time
        from his_control.io.canopen_drive import CanopenDrive, CanopenDriveConfig
        drive = CanopenDrive(CanopenDriveConfig(
            interface='socketcand', host='127.0.0.1', port={port}, channel='can0', node_id=7,
            heartbeat_period_ms=50, heartbeat_timeout_s=2.0, tpdo_period_ms=20,
            pdo_timeout_s=2.0, sdo_timeout_s=1.0))
        drive.open(time.monotonic_ns())
        drive.enable(time.monotonic_ns(), 5.0)
        drive.set_velocity(10.0, time.monotonic_ns())
        while True:       # until SIGKILL: no close, no disable
            time.sleep(1.0)
    ''')


# When the hub goes, python-can's cyclic task sending the simulated drive's heartbeat dies
# with BrokenPipeError in its own thread; that is the bus down.
@pytest.mark.filterwarnings('ignore::pytest.PytestUnhandledThreadExceptionWarning')
def test_killed_host_process_the_drive_stops_and_a_new_host_recovers() -> None:
    """motor_drive and the simulated rig as two processes over the CAN hub; SIGKILL."""
    hub = CanHub().start()
    sim = SimulatedCia402Drive(can.Bus(interface='socketcand', host='127.0.0.1',
                                       port=hub.port, channel='can0'), 7).start()
    proc = subprocess.Popen([sys.executable, '-c', _killed_host_script(hub.port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    drive: CanopenDrive | None = None
    try:
        if not sim.wait_until(lambda s: abs(s.commanded_speed_rad_s() - 10.0) < 1e-2, 30.0):
            proc.kill()
            _, err = proc.communicate(timeout=WAIT_S)
            raise AssertionError(f'the host process did not start the drive: '
                                 f'{err.decode(errors="replace")[-2000:]}')
        assert sim.consumer == (127, CONSUMER_S)
        assert_within_the_consumer_time(time_to_stop(sim, proc.kill))
        assert proc.wait(timeout=WAIT_S) != 0
        assert sim.state == 'quick_stop_active' and sim.host_heartbeat_lost
        assert cia402.EMCY_HEARTBEAT_ERROR in sim.emcy_sent
        # motor_drive restarted: its heartbeat back, the enable walk from quick stop active
        # through switch on disabled, and the motor follows it again.
        drive = CanopenDrive(CanopenDriveConfig(
            interface='socketcand', host='127.0.0.1', port=hub.port, channel='can0',
            node_id=7, heartbeat_period_ms=50, heartbeat_timeout_s=2.0, tpdo_period_ms=20,
            pdo_timeout_s=2.0, sdo_timeout_s=1.0))
        drive.open(now())
        assert sim.wait_until(lambda s: not s.host_heartbeat_lost, WAIT_S)
        assert sim.emcy_sent[-1] == 0x0000                      # the error gone
        drive.enable(now(), WAIT_S)
        drive.set_velocity(3.0, now())
        assert sim.wait_until(lambda s: abs(s.commanded_speed_rad_s() - 3.0) < 1e-2, WAIT_S)
        # The bus cut under both: the drive stops by itself again.
        assert_within_the_consumer_time(time_to_stop(sim, hub.stop))
        assert sim.state == 'quick_stop_active' and sim.heartbeat_errors == 2
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=WAIT_S)
        if proc.stderr is not None:
            proc.stderr.close()
        if drive is not None:
            drive.close()
        sim.stop()
        hub.stop()


def test_mute_the_drive_stops_by_itself_and_recovers_by_enable(rig: Rig) -> None:
    rig.running(5.0)
    assert_within_the_consumer_time(time_to_stop(rig.sim, lambda: rig.sim.inject('mute')))
    assert rig.sim.state == 'quick_stop_active' and rig.sim.heartbeat_errors == 1
    assert cia402.EMCY_HEARTBEAT_ERROR not in rig.sim.emcy_sent   # off the bus: not sent
    poll_until(rig.drive, has_problem('heartbeat lost'))
    rig.sim.clear()
    # The host's heartbeat heard again ends the error; the motor stays stopped until the
    # host's enable sequence (quick stop -> switch on disabled -> ... -> operation enabled).
    assert rig.sim.wait_until(lambda s: not s.host_heartbeat_lost, WAIT_S)
    fb = poll_until(rig.drive, lambda fb: not fb.problems)
    assert fb.state == 'quick_stop_active' and stopped(rig.sim)
    rig.drive.enable(now(), WAIT_S)
    rig.drive.set_velocity(5.0, now())
    assert rig.sim.wait_until(lambda s: abs(s.commanded_speed_rad_s() - 5.0) < 1e-3, WAIT_S)
    assert poll_until(rig.drive, lambda fb: fb.enabled).state == 'operation_enabled'


def test_abort_option_fault_goes_to_fault_and_fault_reset_recovers(rig: Rig) -> None:
    rig.running(5.0)
    rig.sim.write_object(cia402.ABORT_CONNECTION_OPTION, 0, cia402.ABORT_FAULT)
    assert_within_the_consumer_time(time_to_stop(rig.sim, lambda: rig.sim.inject('mute')))
    assert rig.sim.wait_until(lambda s: s.state == 'fault', WAIT_S)
    rig.sim.clear()
    assert rig.sim.wait_until(lambda s: not s.host_heartbeat_lost, WAIT_S)
    poll_until(rig.drive, lambda fb: fb.state == 'fault')
    with pytest.raises(DriveError, match='fault_reset first'):
        rig.drive.enable(now(), 1.0)
    rig.drive.fault_reset(now(), WAIT_S)     # the cause (the lost host) is gone: succeeds
    poll_until(rig.drive, lambda fb: fb.state == 'switch_on_disabled' and not fb.problems)
    rig.drive.enable(now(), WAIT_S)
    rig.drive.set_velocity(2.0, now())
    assert rig.sim.wait_until(lambda s: abs(s.commanded_speed_rad_s() - 2.0) < 1e-3, WAIT_S)


def test_consumer_off_the_motor_keeps_running_without_the_host() -> None:
    r = Rig()
    try:
        r.drive.open(now())                        # a host with the consumer on, then gone
        assert r.sim.consumer == (127, CONSUMER_S)
        r.drive.close()
        r.drive = CanopenDrive(r.host_config(host_heartbeat_timeout_ms=0))
        r.running(5.0)
        assert r.sim.consumer == (0, 0.0)          # switched off by the new host
        assert r.sim.read_object(cia402.CONSUMER_HEARTBEAT, 1) == 0
        errors = r.sim.heartbeat_errors
        heartbeat = r.drive.host_heartbeat
        assert heartbeat is not None
        heartbeat.stop()
        # Unsafe and documented: no heartbeat for over 3 consumer times, still running.
        assert not r.sim.wait_until(stopped, 3 * CONSUMER_S + 0.1)
        assert r.sim.commanded_speed_rad_s() == pytest.approx(5.0, abs=1e-3)
        assert r.sim.state == 'operation_enabled' and r.sim.heartbeat_errors == errors
    finally:
        r.close()


def test_the_drive_refuses_a_consumer_entry_for_itself(rig: Rig) -> None:
    with pytest.raises(SdoAbortedError):
        rig.sim.write_object(cia402.CONSUMER_HEARTBEAT, 1,
                             cia402.consumer_heartbeat_entry(NODE, 300))
    rig.sim.write_object(cia402.CONSUMER_HEARTBEAT, 1, cia402.consumer_heartbeat_entry(9, 250))
    assert rig.sim.consumer == (9, 0.25)
    rig.sim.write_object(cia402.CONSUMER_HEARTBEAT, 1, cia402.consumer_heartbeat_entry(9, 0))
    assert rig.sim.consumer == (0, 0.0)


def test_consumer_entry_encoding() -> None:
    assert cia402.consumer_heartbeat_entry(127, 300) == 0x007F012C
    assert cia402.decode_consumer_heartbeat(0xAB7F012C) == (127, 300)   # reserved bits
    with pytest.raises(ValueError):
        cia402.consumer_heartbeat_entry(128, 300)
    with pytest.raises(ValueError):
        cia402.consumer_heartbeat_entry(1, 65536)


@pytest.mark.parametrize('fields,name', [
    (dict(node_id=5, host_node_id=5), 'host_node_id'),
    (dict(host_node_id=0), 'host_node_id'),
    (dict(host_node_id=128), 'host_node_id'),
    (dict(host_heartbeat_period_ms=0), 'host_heartbeat_period_ms'),
    (dict(host_heartbeat_period_ms=100, host_heartbeat_timeout_ms=200),
     'host_heartbeat_timeout_ms'),
    (dict(host_heartbeat_period_ms=100, host_heartbeat_timeout_ms=150),
     'host_heartbeat_timeout_ms'),
    (dict(host_heartbeat_timeout_ms=65536), 'host_heartbeat_timeout_ms'),
    (dict(host_heartbeat_timeout_ms=-1), 'host_heartbeat_timeout_ms'),
])
def test_host_heartbeat_configuration_is_checked(fields: dict[str, int], name: str) -> None:
    with pytest.raises(ConfigError, match=f'canopen_drive.{name}='):
        CanopenDriveConfig.from_mapping(fields)


def test_host_heartbeat_configuration_accepted() -> None:
    default = CanopenDriveConfig()
    assert (default.host_node_id, default.host_heartbeat_period_ms,
            default.host_heartbeat_timeout_ms) == (127, 100, 300)
    CanopenDriveConfig(host_heartbeat_period_ms=100, host_heartbeat_timeout_ms=201)
    CanopenDriveConfig(host_heartbeat_timeout_ms=0)                    # off: allowed
    CanopenDriveConfig(node_id=127, host_node_id=126)


def test_an_eds_without_the_consumer_object(tmp_path: Path) -> None:
    text = config_path('drives/cia402_velocity.eds').read_text()
    kept = [block for block in text.split('\n\n') if not block.lstrip().startswith('[1016')]
    eds = tmp_path / 'no_consumer.eds'
    eds.write_text('\n\n'.join(kept))
    with pytest.raises(ConfigError, match='0x1016:01.*host_heartbeat_timeout_ms = 0'):
        CanopenDrive(CanopenDriveConfig(interface='virtual', eds_path=str(eds))).open(now())
    r = Rig(eds_path=str(eds), host_heartbeat_timeout_ms=0)   # unsafe, but it runs
    try:
        r.running(1.0)
        assert r.sim.consumer == (0, 0.0)
    finally:
        r.close()
