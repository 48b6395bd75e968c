"""CiA 402 velocity drive over CANopen: the :class:`~his_control.io.drive.MotorDrive` backend.

Built on python-canopen: one ``canopen.Network`` on a python-can bus (``socketcan`` on the
rig; ``virtual`` or ``socketcand`` against the simulated drive), one ``RemoteNode`` with the
drive's EDS. :meth:`CanopenDrive.open` checks the node answers (identity 0x1018, statusword)
and configures it by SDO in pre-operational: profile velocity mode (0x6060 = 3, checked in
0x6061), the PDOs, the producer heartbeat, the drive's supervision of the host (below); then
starts it (NMT operational).

The drive supervises the host (CiA 301 heartbeat consumer): from :meth:`CanopenDrive.open` to
:meth:`CanopenDrive.close` the host sends its own heartbeat (0x700 + ``host_node_id``, NMT
state operational, every ``host_heartbeat_period_ms``) from a thread of this process, and
configures the drive to expect it: 0x1016:01 = host_node_id << 16 | host_heartbeat_timeout_ms,
and the abort connection option 0x6007 = 3 (quick stop) where the drive has that object. A
host that dies (SIGKILL, a crash, the process stopped) or a bus cut stops its heartbeat, and
the drive quick-stops the motor by itself within the timeout, the last target velocity
notwithstanding. ``host_heartbeat_timeout_ms = 0`` turns that off (0x1016:01 = 0): unsafe,
the drive then keeps running at the last target when the host goes. The heartbeat is a
thread's, not the kernel's (socketcan's broadcast manager would go on sending for a stopped
process); a host process that is alive but hung keeps it, so the host's own command timeout
and supervision still matter.

PDOs (a PDO holds 8 bytes, so statusword, velocity and position do not fit in one):

* RPDO1: controlword 0x6040 + target velocity 0x60FF, sent on every command;
* TPDO1: statusword 0x6041 + velocity actual 0x606C;
* TPDO2: position actual 0x6064, + torque 0x6077 and current 0x6078 where the EDS has them;

both TPDOs event driven (transmission type 255) with the configured event timer.

Supervision, reported in ``poll().problems``: the drive's heartbeat older than
``heartbeat_timeout_s`` (or an NMT state other than operational in it), a TPDO older than
``pdo_timeout_s``, every EMCY received (kept until a successful :meth:`fault_reset`), the
statusword's fault. Ages are measured on the caller's clock: a heartbeat or PDO counts as
received at the first ``poll`` that sees it, so an age is at most one poll interval short.

Units: positions in ``counts_per_rev`` per revolution, velocities in the drive's unit
(``velocity_units_per_rad_s``; 0 = position units per second, the EDS's), current and torque
per mille of the rated values 0x6075/0x6076 unless a scale is given. Converted here once:
everything out of this class is SI.

Threads: canopen calls the heartbeat, EMCY and TPDO callbacks on python-can's Notifier
thread; they only record what came, under a lock. Every method is for one caller thread.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import socket
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Callable

import canopen
from canopen.emcy import EmcyError
from canopen.nmt import NMT_STATES
from canopen.objectdictionary import ODArray, ODRecord
from canopen.pdo import PdoMap
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from his_control.core.errors import ConfigError, SampleError
from his_control.io import cia402
from his_control.io.drive import DriveError, DriveFeedback, DriveIdentity
from his_control.resources import config_path

_LOG = logging.getLogger(__name__)


def quiet_socketcand_client() -> None:
    """python-can's socketcand client logs a WARNING for every TCP read that ends inside a
    frame ('Got incomplete message'): a normal event on a stream, not a fault; only its
    errors are kept."""
    logging.getLogger('can.interfaces.socketcand.socketcand').setLevel(logging.ERROR)


_INT32 = (-2 ** 31, 2 ** 31 - 1)
#: Objects the backend cannot work without.
REQUIRED_OBJECTS = (cia402.IDENTITY, cia402.PRODUCER_HEARTBEAT, cia402.CONTROLWORD,
                    cia402.STATUSWORD, cia402.MODES_OF_OPERATION, cia402.MODES_DISPLAY,
                    cia402.TARGET_VELOCITY, cia402.VELOCITY_ACTUAL, cia402.POSITION_ACTUAL,
                    0x1400, 0x1600, 0x1800, 0x1801, 0x1A00, 0x1A01)
#: How long the notifier waits per cycle; short so that close() is prompt.
NOTIFIER_CYCLE_S = 0.1
#: Longest single wait inside enable()/fault_reset() before a command is repeated.
_RETRY_S = 0.1
_NMT_OPERATIONAL = 5


@dataclass(frozen=True)
class CanopenDriveConfig:
    """Where the drive is and its units. Scalars only (a ROS parameter each): 0 or -1 stand
    for 'not given' where noted.

    ``interface``/``channel``/``bitrate`` are python-can's (``socketcan``/``can0`` on the
    rig); ``host``/``port`` are used by ``socketcand`` only. ``velocity_units_per_rad_s``:
    the drive's velocity unit per rad/s (0: position units per second, i.e.
    counts_per_rev / 2 pi; a drive in 0.1 rpm: 60 / (2 pi) * 10 = 95.49).
    ``current_a_per_unit``/``torque_nm_per_unit``: 0 = per mille of the rated current
    (0x6075, mA) / torque (0x6076, mNm) read from the drive; not reported when neither.
    ``vendor_id``/``product_code``: -1 accepts any drive, else open() refuses another.

    ``host_node_id``: the node id of the host's own heartbeat (1..127, not the drive's; 127 by
    default, the top of the range, which drives are rarely given); the drive watches it for
    ``host_heartbeat_timeout_ms`` (more than twice ``host_heartbeat_period_ms``, at most
    65535; 0: the drive does not watch the host, unsafe, see the module).
    """

    eds_path: str = 'drives/cia402_velocity.eds'
    node_id: int = 1
    interface: str = 'socketcan'
    channel: str = 'can0'
    bitrate: int = 500_000
    host: str = '127.0.0.1'
    port: int = 29536
    counts_per_rev: float = 4096.0
    velocity_units_per_rad_s: float = 0.0
    current_a_per_unit: float = 0.0
    torque_nm_per_unit: float = 0.0
    heartbeat_period_ms: int = 100
    heartbeat_timeout_s: float = 0.5
    host_node_id: int = 127
    host_heartbeat_period_ms: int = 100
    host_heartbeat_timeout_ms: int = 300
    tpdo_period_ms: int = 10
    pdo_timeout_s: float = 0.1
    sdo_timeout_s: float = 0.3
    vendor_id: int = -1
    product_code: int = -1

    def __post_init__(self) -> None:
        def refuse(name: str, why: str) -> None:
            raise ConfigError(f'canopen_drive.{name}={getattr(self, name)!r}: {why}')
        if not 1 <= self.node_id <= 127:
            refuse('node_id', 'a CANopen node id is 1..127')
        if not self.interface:
            refuse('interface', 'a python-can interface name is needed')
        if not self.eds_path:
            refuse('eds_path', 'an EDS file is needed')
        if not 0 < self.port < 65536:
            refuse('port', 'must be 1..65535')
        if self.bitrate <= 0:
            refuse('bitrate', 'must be > 0')
        for name in ('counts_per_rev', 'heartbeat_timeout_s', 'pdo_timeout_s',
                     'sdo_timeout_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                refuse(name, 'must be finite and > 0')
        for name in ('velocity_units_per_rad_s', 'current_a_per_unit', 'torque_nm_per_unit'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                refuse(name, 'must be finite and >= 0 (0: the default)')
        if not 1 <= self.heartbeat_period_ms <= 65535:
            refuse('heartbeat_period_ms', 'must be 1..65535 (0x1017 is 16 bits)')
        if self.heartbeat_timeout_s * 1000 <= self.heartbeat_period_ms:
            refuse('heartbeat_timeout_s', 'must be longer than heartbeat_period_ms')
        if not 1 <= self.host_node_id <= 127:
            refuse('host_node_id', 'a CANopen node id is 1..127')
        if self.host_node_id == self.node_id:
            refuse('host_node_id', f'must differ from node_id (the drive\'s, {self.node_id})')
        if not 1 <= self.host_heartbeat_period_ms <= 65535:
            refuse('host_heartbeat_period_ms', 'must be 1..65535')
        timeout = self.host_heartbeat_timeout_ms
        if timeout != 0 and not 2 * self.host_heartbeat_period_ms < timeout <= 65535:
            refuse('host_heartbeat_timeout_ms', f'must be more than twice '
                   f'host_heartbeat_period_ms ({self.host_heartbeat_period_ms} ms) and at '
                   f'most 65535 (0x1016 holds 16 bits), or 0 (the drive does not watch the '
                   f'host: unsafe)')
        if not 1 <= self.tpdo_period_ms <= 65535:
            refuse('tpdo_period_ms', 'must be 1..65535 (the event timer is 16 bits)')
        if self.pdo_timeout_s * 1000 <= self.tpdo_period_ms:
            refuse('pdo_timeout_s', 'must be longer than tpdo_period_ms')
        for name in ('vendor_id', 'product_code'):
            if not -1 <= getattr(self, name) <= 0xFFFFFFFF:
                refuse(name, '-1 (any) or a 32-bit value')

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> CanopenDriveConfig:
        """From a parameter dict; an unknown name or a wrong type is a ConfigError."""
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise ConfigError(f'canopen_drive: unknown parameter(s) {", ".join(unknown)}; '
                              f'known: {", ".join(names)}')
        converted: dict[str, Any] = {}
        for name, value in values.items():
            kind = names[name].type
            try:
                if kind in ('int', int):
                    if isinstance(value, bool) or int(value) != value:
                        raise ValueError('not an integer')
                    converted[name] = int(value)
                elif kind in ('float', float):
                    if isinstance(value, bool):
                        raise ValueError('not a number')
                    converted[name] = float(value)
                else:
                    if not isinstance(value, str):
                        raise ValueError('not a string')
                    converted[name] = value
            except (TypeError, ValueError) as exc:
                raise ConfigError(f'canopen_drive.{name}={value!r}: {exc}') from None
        return cls(**converted)

    @property
    def velocity_factor(self) -> float:
        """Drive velocity units per rad/s."""
        return self.velocity_units_per_rad_s or self.counts_per_rev / (2.0 * math.pi)

    def bus_description(self) -> str:
        if self.interface == 'socketcand':
            return f'socketcand {self.channel}@{self.host}:{self.port}'
        return f'{self.interface}:{self.channel}'


def _consumer_record(od: canopen.ObjectDictionary) -> ODRecord | ODArray | None:
    """The EDS's 0x1016 if it has a sub-index 1, else None."""
    if cia402.CONSUMER_HEARTBEAT not in od:
        return None
    record = od[cia402.CONSUMER_HEARTBEAT]
    if isinstance(record, (ODRecord, ODArray)) and 1 in record:
        return record
    return None


class HostHeartbeat:
    """The host's heartbeat (CiA 301): 0x700 + ``node_id``, one byte, NMT operational, every
    ``period_s`` from a daemon thread of this process, until :meth:`stop`. A failed send is
    counted and logged once (the first after a success) and retried on the next period; after
    a stall the next one goes out at once, never a burst."""

    def __init__(self, network: canopen.Network, node_id: int, period_s: float) -> None:
        self.network = network
        self.can_id = cia402.HEARTBEAT_COB_BASE + node_id
        self.period_s = period_s
        self.sent = 0
        self.errors = 0
        self.last_error = ''
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f'host-heartbeat-0x{self.can_id:03X}')

    def start(self) -> HostHeartbeat:
        self._thread.start()
        return self

    def beat(self) -> None:
        """One heartbeat now, from the caller's thread (after the drive's consumer was set:
        its monitoring starts with the first heartbeat it receives)."""
        self.network.send_message(self.can_id, bytes([cia402.NMT_OPERATIONAL]))
        self.sent += 1

    def stop(self) -> None:
        """No heartbeat after this returns; safe twice."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    @property
    def running(self) -> bool:
        return self._thread.is_alive() and not self._stop.is_set()

    def _run(self) -> None:
        due = time.monotonic()
        failing = False
        while not self._stop.is_set():
            try:
                self.network.send_message(self.can_id, bytes([cia402.NMT_OPERATIONAL]))
                self.sent += 1
                if failing:
                    _LOG.warning('host heartbeat 0x%03X: sent again', self.can_id)
                failing = False
            except Exception as exc:   # the bus failing: the drive will stop by itself
                self.errors += 1
                self.last_error = f'{type(exc).__name__}: {exc}'
                if not failing:
                    _LOG.warning('host heartbeat 0x%03X not sent: %s', self.can_id,
                                 self.last_error)
                failing = True
            due = max(due + self.period_s, time.monotonic())
            self._stop.wait(due - time.monotonic())


class CanopenDrive:
    """A CiA 402 drive in profile velocity mode, as a :class:`MotorDrive`."""

    def __init__(self, config: CanopenDriveConfig) -> None:
        self.config = config
        self._network: canopen.Network | None = None
        self._node: canopen.RemoteNode | None = None
        self.host_heartbeat: HostHeartbeat | None = None
        self._identity: DriveIdentity | None = None
        self._lock = threading.Lock()
        self._status_changed = threading.Condition(self._lock)
        self._listener: Callable[[], None] | None = None
        self._reset_rx()
        self._controlword = cia402.CW_DISABLE_VOLTAGE
        self._target_units = 0
        self._current_scale: float | None = None
        self._torque_scale: float | None = None
        self._tpdo_names: dict[int, str] = {}
        self._seen_hb = 0
        self._seen_tpdo: dict[int, int] = {}
        self._hb_stamp_ns = 0
        self._tpdo_stamp_ns: dict[int, int] = {}

    def _reset_rx(self) -> None:
        """What the Notifier thread records (under the lock)."""
        self._statusword: int | None = None
        self._values: dict[int, int] = {}
        self._tpdo_count: dict[int, int] = {}
        self.tpdo_malformed = 0
        self._hb_count = 0
        self._nmt_state: int | None = None
        self._emcy: dict[int, str] = {}

    # -- MotorDrive -------------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        return self._network is not None

    @property
    def state(self) -> str:
        """The drive's power state from the latest statusword ('unknown' before one)."""
        with self._lock:
            return self._state_locked()

    def open(self, now_ns: int) -> DriveIdentity:
        """Connect, check the node answers, configure it and start it (see the module)."""
        if self._identity is not None:
            return self._identity
        cfg = self.config
        path = config_path(cfg.eds_path)
        try:
            od = canopen.import_od(str(path), cfg.node_id)
        except Exception as exc:
            raise ConfigError(f'canopen_drive.eds_path={str(path)!r}: cannot be read: '
                              f'{exc}') from exc
        missing = [f'0x{i:04X}' for i in REQUIRED_OBJECTS if i not in od]
        if missing:
            raise ConfigError(f'canopen_drive.eds_path={str(path)!r}: no object(s) '
                              f'{", ".join(missing)} (a CiA 402 velocity drive needs them)')
        if cfg.host_heartbeat_timeout_ms and _consumer_record(od) is None:
            raise ConfigError(
                f'canopen_drive.eds_path={str(path)!r}: no consumer heartbeat object '
                f'0x1016:01, so the drive cannot watch the host (host_heartbeat_timeout_ms = '
                f'0 runs without it: unsafe, the drive keeps running when the host goes)')
        node = canopen.RemoteNode(cfg.node_id, od)
        node.sdo.RESPONSE_TIMEOUT = cfg.sdo_timeout_s
        node.sdo.MAX_RETRIES = 1
        network = canopen.Network()
        network.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
        network.add_node(node)
        node.nmt.add_heartbeat_callback(self._on_heartbeat)
        node.emcy.add_callback(self._on_emcy)
        for number in (1, 2):
            node.tpdo[number].add_callback(self._on_tpdo)
        with self._lock:
            self._reset_rx()
        self._connect(network)
        self._network, self._node = network, node
        try:
            identity = self._read_identity()
            self._configure(now_ns)
        except BaseException:
            self.close()
            raise
        self._identity = identity
        return identity

    def enable(self, now_ns: int, timeout_s: float) -> None:
        """Walk the state machine to operation enabled, target velocity 0 all the way;
        DriveError naming the state reached on timeout, or at once in fault."""
        self._require_open('enable')
        deadline = time.monotonic() + timeout_s
        self._target_units = 0
        while True:
            with self._lock:
                state = self._state_locked()
                count = self._tpdo_count.get(1, 0)
            if state == 'operation_enabled':
                self._controlword = cia402.CW_ENABLE_OPERATION
                return
            if state in cia402.FAULT_STATES:
                raise DriveError(f'enable: the drive is in {state} '
                                 f'({self._emcy_text() or "no EMCY"}); fault_reset first')
            word = cia402.next_controlword(state)
            if word is not None:
                self._send(word, 0)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise DriveError(f'enable: the drive reached {state} '
                                 f'(statusword {self._statusword_text()}), not '
                                 f'operation_enabled, within {timeout_s:g} s')
            self._wait_tpdo(count, min(remaining, _RETRY_S))

    def set_velocity(self, rad_s: float, now_ns: int) -> None:
        """Send the target velocity (drive units, rounded, saturated to int32) by RPDO."""
        self._require_open('set_velocity')
        if not math.isfinite(rad_s):
            raise SampleError(f'set_velocity: {rad_s} rad/s is not finite')
        units = round(rad_s * self.config.velocity_factor)
        self._target_units = max(_INT32[0], min(_INT32[1], units))
        self._send(self._controlword, self._target_units)

    def quick_stop(self, now_ns: int) -> None:
        """Controlword quick stop with target 0: the drive stops on its quick stop ramp and
        stays in quick stop active until disabled (or enabled again)."""
        self._require_open('quick_stop')
        self._target_units = 0
        self._send(cia402.CW_QUICK_STOP, 0)

    def disable(self, now_ns: int) -> None:
        """Disable voltage, target 0: to switch on disabled, the motor unpowered."""
        self._require_open('disable')
        self._target_units = 0
        self._send(cia402.CW_DISABLE_VOLTAGE, 0)

    def fault_reset(self, now_ns: int, timeout_s: float) -> None:
        """Rising edge on controlword bit 7 until the drive leaves fault; the EMCYs kept are
        cleared then. A drive not in fault only has its EMCYs cleared."""
        self._require_open('fault_reset')
        deadline = time.monotonic() + timeout_s
        self._target_units = 0
        while True:
            with self._lock:
                state = self._state_locked()
                count = self._tpdo_count.get(1, 0)
            if state not in cia402.FAULT_STATES:
                with self._lock:
                    self._emcy.clear()
                self._send(cia402.CW_DISABLE_VOLTAGE, 0)   # bit 7 low again
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise DriveError(f'fault_reset: the drive is still in {state} after '
                                 f'{timeout_s:g} s ({self._emcy_text() or "no EMCY"})')
            if state == 'fault':
                self._send(cia402.CW_DISABLE_VOLTAGE, 0)
                self._send(cia402.CW_FAULT_RESET, 0)
            self._wait_tpdo(count, min(remaining, 2 * _RETRY_S))

    def poll(self, now_ns: int) -> DriveFeedback:
        """The latest TPDO values in SI, and what is overdue or wrong at ``now_ns``."""
        self._require_open('poll')
        cfg = self.config
        with self._lock:
            hb_count, nmt_state = self._hb_count, self._nmt_state
            counts = dict(self._tpdo_count)
            values = dict(self._values)
            statusword = self._statusword
            state = self._state_locked()
            emcy = dict(self._emcy)
        if hb_count != self._seen_hb:
            self._seen_hb, self._hb_stamp_ns = hb_count, now_ns
        for number, count in counts.items():
            if count != self._seen_tpdo.get(number, 0):
                self._seen_tpdo[number] = count
                self._tpdo_stamp_ns[number] = now_ns
        problems: list[str] = []
        age = (now_ns - self._hb_stamp_ns) / 1e9
        if age > cfg.heartbeat_timeout_s:
            problems.append(f'heartbeat lost: none from node {cfg.node_id} for {age:.2f} s '
                            f'(timeout {cfg.heartbeat_timeout_s:g} s)')
        elif nmt_state is not None and nmt_state != _NMT_OPERATIONAL:
            name = NMT_STATES.get(nmt_state, str(nmt_state))
            problems.append(f'NMT state {name} in the heartbeat of node {cfg.node_id} '
                            f'(not OPERATIONAL)')
        for number, names in self._tpdo_names.items():
            age = (now_ns - self._tpdo_stamp_ns.get(number, now_ns)) / 1e9
            if age > cfg.pdo_timeout_s:
                problems.append(f'PDO overdue: TPDO{number} ({names}) none for {age:.2f} s '
                                f'(timeout {cfg.pdo_timeout_s:g} s)')
        problems += [f'EMCY 0x{code:04X} ({text}) from node {cfg.node_id}'
                     for code, text in emcy.items()]
        if state in cia402.FAULT_STATES:
            problems.append(f'drive in {state} (statusword 0x{statusword or 0:04X})')
        current = values.get(cia402.CURRENT_ACTUAL)
        torque = values.get(cia402.TORQUE_ACTUAL)
        return DriveFeedback(
            stamp_ns=self._tpdo_stamp_ns.get(1, now_ns),
            position_rad=values.get(cia402.POSITION_ACTUAL, 0) * 2.0 * math.pi
            / cfg.counts_per_rev,
            velocity_rad_s=values.get(cia402.VELOCITY_ACTUAL, 0) / cfg.velocity_factor,
            state=state,
            current_a=(current * self._current_scale
                       if current is not None and self._current_scale else None),
            torque_nm=(torque * self._torque_scale
                       if torque is not None and self._torque_scale else None),
            problems=tuple(problems))

    def close(self) -> None:
        """Disable voltage if still enabled (best effort), stop the host's heartbeat, leave the
        bus; safe twice. The drive's consumer stays set: it reports the host gone (EMCY 0x8130)
        after the timeout, and stops the motor if the disable did not arrive."""
        network, self._network = self._network, None
        self._identity = None
        if network is None:
            return
        try:
            if self.state in ('operation_enabled', 'quick_stop_active') and \
                    self._node is not None:
                self._write_rpdo(cia402.CW_DISABLE_VOLTAGE, 0)
        except Exception as exc:
            _LOG.warning('canopen drive: disable at close failed: %s', exc)
        self._stop_host_heartbeat()
        try:
            network.disconnect()
        except Exception as exc:
            _LOG.warning('canopen drive: disconnect: %s', exc)
        self._node = None

    # -- open's steps -----------------------------------------------------------------

    def _connect(self, network: canopen.Network) -> None:
        cfg = self.config
        kwargs: dict[str, Any] = {'interface': cfg.interface, 'channel': cfg.channel,
                                  'bitrate': cfg.bitrate}
        if cfg.interface == 'socketcand':
            # python-can's client retries a refused connection for 10 s: check it first.
            try:
                socket.create_connection((cfg.host, cfg.port), cfg.sdo_timeout_s).close()
            except OSError as exc:
                raise DriveError(f'CAN bus {cfg.bus_description()}: no socketcand server '
                                 f'answers ({exc})') from exc
            kwargs.update(host=cfg.host, port=cfg.port)
            quiet_socketcand_client()
        try:
            network.connect(**kwargs)
        except Exception as exc:
            try:
                network.disconnect()
            except Exception:
                pass
            raise DriveError(f'CAN bus {cfg.bus_description()} cannot be opened: '
                             f'{type(exc).__name__}: {exc}') from exc

    def _read_identity(self) -> DriveIdentity:
        cfg = self.config
        try:
            vendor = self._upload_int(cia402.IDENTITY, 1)
        except SdoCommunicationError as exc:
            raise DriveError(
                f'node {cfg.node_id} does not answer on {cfg.bus_description()} (no SDO '
                f'response to 0x1018:01 within {cfg.sdo_timeout_s:g} s): wrong node_id, '
                f'drive unpowered or bus down') from exc
        values = {'vendor_id': f'0x{vendor:08X}'}
        for name, sub in cia402.IDENTITY_SUBS.items():
            if sub == 1:
                continue
            try:
                values[name] = f'0x{self._upload_int(cia402.IDENTITY, sub):08X}'
            except SdoAbortedError:
                values[name] = 'n/a'
        for name in ('vendor_id', 'product_code'):
            expected = getattr(cfg, name)
            if expected >= 0 and values[name] != f'0x{expected:08X}':
                raise DriveError(f'node {cfg.node_id} is not the configured drive: {name} '
                                 f'{values[name]}, expected 0x{expected:08X}')
        values['node_id'] = str(cfg.node_id)
        values['bus'] = cfg.bus_description()
        text = ', '.join(f'{k} {values[k]}' for k in cia402.IDENTITY_SUBS)
        return DriveIdentity(f'CiA 402 drive, node {cfg.node_id} on {cfg.bus_description()}:'
                             f' {text}', values)

    def _configure(self, now_ns: int) -> None:
        cfg = self.config
        node = self._checked_node()
        step = 'host heartbeat'
        try:
            self._start_host_heartbeat()
            step = 'NMT pre-operational'
            node.nmt.state = 'PRE-OPERATIONAL'
            step = 'modes of operation 0x6060 = 3'
            node.sdo[cia402.MODES_OF_OPERATION].raw = cia402.PROFILE_VELOCITY_MODE
            mode = self._upload_int(cia402.MODES_DISPLAY, 0, signed=True)
            if mode != cia402.PROFILE_VELOCITY_MODE:
                raise DriveError(f'node {cfg.node_id} shows mode {mode} in 0x6061 after '
                                 f'0x6060 = 3 (profile velocity)')
            step = 'current/torque scale'
            self._current_scale = self._scale(cfg.current_a_per_unit, 0x6075)
            self._torque_scale = self._scale(cfg.torque_nm_per_unit, 0x6076)
            step = 'PDO mapping'
            self._map_pdos(node)
            step = 'producer heartbeat 0x1017'
            node.sdo[cia402.PRODUCER_HEARTBEAT].raw = cfg.heartbeat_period_ms
            step = 'abort connection option 0x6007 = 3 (quick stop)'
            if cia402.ABORT_CONNECTION_OPTION in node.object_dictionary:
                node.sdo[cia402.ABORT_CONNECTION_OPTION].raw = cia402.ABORT_QUICK_STOP
            step = 'consumer heartbeat 0x1016:01 (the host\'s heartbeat)'
            self._configure_consumer(node)
            if self.host_heartbeat is not None:
                self.host_heartbeat.beat()     # the drive's monitoring starts now
            step = 'statusword 0x6041'
            statusword = self._upload_int(cia402.STATUSWORD, 0)
            with self._lock:
                if self._statusword is None:
                    self._statusword = statusword
            step = 'NMT operational'
            node.nmt.state = 'OPERATIONAL'
            self._wait_operational()
        except (SdoAbortedError, SdoCommunicationError) as exc:
            raise DriveError(f'node {cfg.node_id}: configuring {step} failed: {exc}') from exc
        except DriveError:
            raise
        except Exception as exc:   # the bus failing under us
            raise DriveError(f'node {cfg.node_id}: configuring {step} failed: '
                             f'{type(exc).__name__}: {exc}') from exc
        self._controlword = cia402.CW_DISABLE_VOLTAGE
        self._seen_hb, self._hb_stamp_ns = 0, now_ns
        self._seen_tpdo = {}
        self._tpdo_stamp_ns = {number: now_ns for number in self._tpdo_names}

    def _start_host_heartbeat(self) -> None:
        if self.host_heartbeat is None and self._network is not None:
            self.host_heartbeat = HostHeartbeat(
                self._network, self.config.host_node_id,
                self.config.host_heartbeat_period_ms / 1000.0).start()

    def _stop_host_heartbeat(self) -> None:
        heartbeat, self.host_heartbeat = self.host_heartbeat, None
        if heartbeat is not None:
            heartbeat.stop()

    def _configure_consumer(self, node: canopen.RemoteNode) -> None:
        """0x1016:01 = the host's node id and timeout (0: off), read back; sub 0 raised to 1
        where the drive shows 0 and lets it be written. A drive whose EDS has no 0x1016:01
        cannot watch the host: ConfigError unless the timeout is 0."""
        cfg = self.config
        record = _consumer_record(node.object_dictionary)
        if record is None:
            return   # only with the timeout 0 (open() refuses such an EDS otherwise)
        if cfg.host_heartbeat_timeout_ms == 0:
            _LOG.warning('canopen drive: node %d does not watch the host '
                         '(host_heartbeat_timeout_ms = 0): it keeps running at the last '
                         'target velocity if the host goes', cfg.node_id)
        entry = (0 if cfg.host_heartbeat_timeout_ms == 0 else
                 cia402.consumer_heartbeat_entry(cfg.host_node_id,
                                                 cfg.host_heartbeat_timeout_ms))
        if 0 in record and self._upload_int(cia402.CONSUMER_HEARTBEAT, 0) < 1:
            if not record[0].writable:
                raise DriveError(f'node {cfg.node_id}: 0x1016:00 shows no consumer '
                                 f'heartbeat entry and is read-only')
            node.sdo[cia402.CONSUMER_HEARTBEAT][0].raw = 1
        node.sdo[cia402.CONSUMER_HEARTBEAT][1].raw = entry
        back = self._upload_int(cia402.CONSUMER_HEARTBEAT, 1)
        if back != entry:
            raise DriveError(f'node {cfg.node_id}: 0x1016:01 reads 0x{back:08X} after '
                             f'writing 0x{entry:08X}')

    def _wait_operational(self) -> None:
        """Wait for a heartbeat that shows NMT operational (the start confirmed, the
        heartbeat producer working); DriveError after heartbeat_timeout_s."""
        cfg = self.config
        deadline = time.monotonic() + cfg.heartbeat_timeout_s
        with self._status_changed:
            start_count = self._hb_count
            while self._hb_count == start_count or self._nmt_state != _NMT_OPERATIONAL:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    seen = ('no heartbeat' if self._hb_count == start_count else
                            f'heartbeat state {self._nmt_state}')
                    raise DriveError(f'node {cfg.node_id}: not operational after NMT start '
                                     f'({seen} within {cfg.heartbeat_timeout_s:g} s)')
                self._status_changed.wait(remaining)

    def _scale(self, given: float, rated_index: int) -> float | None:
        """Per unit of 0x6077/0x6078: as given, else from the rated value (per mille)."""
        if given > 0:
            return given
        node = self._checked_node()
        if rated_index not in node.object_dictionary:
            return None
        try:
            rated_milli = self._upload_int(rated_index, 0)
        except SdoAbortedError:
            return None
        return rated_milli / 1e6 if rated_milli > 0 else None

    def _map_pdos(self, node: canopen.RemoteNode) -> None:
        cfg = self.config
        od = node.object_dictionary
        rpdo = node.rpdo[1]
        rpdo.clear()
        rpdo.add_variable(cia402.CONTROLWORD)
        rpdo.add_variable(cia402.TARGET_VELOCITY)
        rpdo.cob_id = 0x200 + cfg.node_id
        rpdo.trans_type = 255
        rpdo.enabled = True
        rpdo.save()
        layout = {1: [cia402.STATUSWORD, cia402.VELOCITY_ACTUAL],
                  2: [cia402.POSITION_ACTUAL] + [i for i in (cia402.TORQUE_ACTUAL,
                                                             cia402.CURRENT_ACTUAL)
                                                 if i in od]}
        self._tpdo_names = {}
        for number, indexes in layout.items():
            tpdo = node.tpdo[number]
            tpdo.clear()
            for index in indexes:
                tpdo.add_variable(index)
            tpdo.cob_id = 0x180 + 0x100 * (number - 1) + cfg.node_id
            tpdo.trans_type = 255
            tpdo.event_timer = cfg.tpdo_period_ms
            tpdo.enabled = True
            tpdo.save()
            self._tpdo_names[number] = ', '.join(f'0x{i:04X}' for i in indexes)

    # -- helpers ----------------------------------------------------------------------

    def _checked_node(self) -> canopen.RemoteNode:
        if self._node is None:
            raise DriveError('canopen drive: not open')
        return self._node

    def _require_open(self, what: str) -> None:
        if self._network is None or self._identity is None:
            raise DriveError(f'{what}: the CANopen drive is not open')

    def _upload_int(self, index: int, subindex: int, signed: bool = False) -> int:
        data = self._checked_node().sdo.upload(index, subindex)
        return int.from_bytes(data, 'little', signed=signed)

    def _send(self, controlword: int, target_units: int) -> None:
        try:
            self._write_rpdo(controlword, target_units)
        except Exception as exc:
            raise DriveError(f'node {self.config.node_id}: RPDO not sent on '
                             f'{self.config.bus_description()}: {type(exc).__name__}: '
                             f'{exc}') from exc
        self._controlword = controlword

    def _write_rpdo(self, controlword: int, target_units: int) -> None:
        rpdo = self._checked_node().rpdo[1]
        rpdo[cia402.CONTROLWORD].raw = controlword
        rpdo[cia402.TARGET_VELOCITY].raw = target_units
        rpdo.transmit()

    def _wait_tpdo(self, count: int, timeout_s: float) -> None:
        """Wait for a TPDO1 after the ``count``-th (a fresh statusword), at most timeout_s."""
        deadline = time.monotonic() + timeout_s
        with self._status_changed:
            while self._tpdo_count.get(1, 0) == count:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return
                self._status_changed.wait(remaining)

    def _state_locked(self) -> str:
        if self._statusword is None:
            return 'unknown'
        return cia402.decode_statusword(self._statusword)

    def _statusword_text(self) -> str:
        with self._lock:
            word = self._statusword
        return 'none received' if word is None else f'0x{word:04X}'

    def _emcy_text(self) -> str:
        with self._lock:
            return ', '.join(f'EMCY 0x{c:04X} ({t})' for c, t in self._emcy.items())

    # -- Notifier thread --------------------------------------------------------------

    def _on_heartbeat(self, nmt_state: int) -> None:
        with self._status_changed:
            self._hb_count += 1
            self._nmt_state = nmt_state
            self._status_changed.notify_all()

    def _on_emcy(self, entry: EmcyError) -> None:
        if entry.code & 0xFF00 == 0:
            return   # the drive's error reset; ours are cleared by fault_reset()
        with self._lock:
            self._emcy[entry.code] = entry.get_desc() or 'no description'

    def _on_tpdo(self, pdo_map: PdoMap) -> None:
        number = 1 if pdo_map.cob_id == 0x180 + self.config.node_id else 2
        try:
            decoded = {var.index: int(var.raw) for var in pdo_map.map}
        except Exception:
            with self._lock:
                self.tpdo_malformed += 1
            return
        with self._status_changed:
            self._values.update(decoded)
            if cia402.STATUSWORD in decoded:
                self._statusword = decoded[cia402.STATUSWORD]
            self._tpdo_count[number] = self._tpdo_count.get(number, 0) + 1
            self._status_changed.notify_all()
            listener = self._listener if number == max(self._tpdo_names, default=1) else None
        if listener is not None:
            listener()          # the last TPDO of a set (position): the feedback is whole

    def set_listener(self, listener: Callable[[], None] | None) -> None:
        """Called (from python-can's Notifier thread) when the last TPDO of a feedback set
        has arrived: the node can publish the drive's state at once instead of at its next
        poll."""
        with self._lock:
            self._listener = listener
