"""A simulated CiA 402 velocity drive on a CANopen bus, for tests and the simulated rig.

:class:`SimulatedCia402Drive` is a ``canopen.LocalNode`` (the EDS the host uses, by default
``config/drives/cia402_velocity.eds``) on its own ``canopen.Network`` over a python-can bus:
an SDO server, the NMT slave with its heartbeat producer (0x1017), RPDOs taken in and TPDOs
sent (event driven: on every statusword change and on each TPDO's event timer, or by
:meth:`publish`), the CiA 402 power state machine driven by controlword writes (SDO or RPDO),
profile velocity mode only, and EMCY on a fault. What a real drive would do with the motor
is left to the caller: :meth:`commanded_speed_rad_s` is what the motor is told,
:meth:`set_feedback` what the drive measures (the rig's motor state), both SI; the drive's
units are converted here once, as the host's configuration does.

The drive supervises the host (CiA 301 heartbeat consumer, one entry): with 0x1016:01 =
node id << 16 | time in ms (time 0: off), it watches that node's heartbeat; monitoring starts
with the first heartbeat received (after the entry is written, and again after each loss).
None within the time after the last one is a heartbeat error: EMCY 0x8130 (counted in
:attr:`SimulatedCia402Drive.heartbeat_errors`) and the reaction of the abort connection
option 0x6007: 0 none (the motor keeps running), 1 a fault (code 0x8130), 2 disable voltage,
3 the quick stop command (to quick stop active from operation enabled; the EDS's quick stop
option 6 keeps it there); a manufacturer's (negative) code counts as a fault. After a quick
stop for a lost host the way back is through switch on disabled (disable voltage, then the
enable sequence), never straight back by enable operation. The host's heartbeat back ends the
error: the error code cleared and EMCY 0x0000 sent, or, after a fault, the cause gone so
that the host's fault reset succeeds.

Faults for tests: :meth:`inject` ``'mute'`` (off the bus: no SDO answers, no heartbeat, no
PDOs, and nothing heard either, so the host's heartbeat is lost too and the drive stops the
motor by itself), ``'heartbeat_stop'``, ``'pdo_stop'``, ``'fault'`` (to fault with an EMCY,
latched until the host's fault reset, which only succeeds after :meth:`clear` removed the
cause).

Threads: canopen's callbacks run on the network's python-can Notifier thread, the TPDO timer
on its own; the rig calls the coupling methods from a third. One lock guards the state.
No ROS, no clock of the caller's: the timers are real time, as a drive's are.
"""
from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import canopen
from canopen.objectdictionary import ODVariable
from canopen.pdo import PdoBase, PdoMap, PdoMaps
from canopen.sdo import SdoAbortedError

from his_control.core.errors import ConfigError
from his_control.io import cia402
from his_control.resources import config_path

_LOG = logging.getLogger(__name__)

#: The EDS both the host and this simulation use unless told otherwise.
DEFAULT_EDS = 'drives/cia402_velocity.eds'
INJECTIONS = ('mute', 'heartbeat_stop', 'pdo_stop', 'fault')
#: SDO abort codes (CiA 301) the simulated drive answers with.
ABORT_VALUE_RANGE = 0x06090030
ABORT_NOT_NOW = 0x08000022
_INT32 = (-2 ** 31, 2 ** 31 - 1)
_INT16 = (-2 ** 15, 2 ** 15 - 1)
#: Longest wait of the TPDO timer thread, so stop() is prompt.
_MAX_TIMER_WAIT_S = 0.05


@dataclass(frozen=True)
class SimDriveIdentity:
    """The values the simulated drive reports in 0x1018."""

    vendor_id: int = 0x00000000
    product_code: int = 0x00000402
    revision: int = 0x00010000
    serial: int = 0x00000001


def _clamp(value: int, limits: tuple[int, int]) -> int:
    return max(limits[0], min(limits[1], value))


def _wrap_int32(value: int) -> int:
    return (value + 2 ** 31) % 2 ** 32 - 2 ** 31


def _maps(pdo: PdoBase) -> PdoMaps:
    """A node's PDO maps (canopen types them optional; a node always has them)."""
    if pdo.map is None:
        raise ConfigError('the EDS defines no PDO of this kind')
    return pdo.map


def error_register_for(code: int) -> int:
    """0x1001's bits for an EMCY error code: generic, plus current / voltage / temperature /
    communication where the code's class says so."""
    register = 0x01
    register |= {0x2: 0x02, 0x3: 0x04, 0x4: 0x08}.get(code >> 12, 0)
    if code & 0xFF00 == 0x8100:
        register |= 0x10
    return register


class SimulatedCia402Drive:
    """A CiA 402 drive in profile velocity mode on ``bus`` (which it takes over: :meth:`stop`
    shuts it down). Call :meth:`start`, then drive it from a CANopen master."""

    def __init__(self, bus: can.BusABC, node_id: int = 1, *,
                 eds_path: str | Path | None = None,
                 counts_per_rev: float = 4096.0,
                 velocity_units_per_rad_s: float | None = None,
                 identity: SimDriveIdentity = SimDriveIdentity(),
                 tpdo_period_s: float | None = None) -> None:
        """``counts_per_rev`` and ``velocity_units_per_rad_s`` (default: counts/s) as the
        host's configuration; ``tpdo_period_s`` overrides the TPDOs' event timers (None:
        each TPDO's 0x18xx:05, as the host configured it)."""
        if not 1 <= node_id <= 127:
            raise ConfigError(f'node_id={node_id}: a CANopen node id is 1..127')
        if not counts_per_rev > 0:
            raise ConfigError(f'counts_per_rev={counts_per_rev}: must be > 0')
        self.node_id = node_id
        self.counts_per_rev = float(counts_per_rev)
        self.velocity_units_per_rad_s = (float(velocity_units_per_rad_s)
                                         if velocity_units_per_rad_s is not None
                                         else self.counts_per_rev / (2.0 * math.pi))
        if not self.velocity_units_per_rad_s > 0:
            raise ConfigError('velocity_units_per_rad_s must be > 0')
        self.tpdo_period_s = tpdo_period_s
        path = config_path(eds_path if eds_path is not None else DEFAULT_EDS)
        try:
            od = canopen.import_od(str(path), node_id)
        except Exception as exc:
            raise ConfigError(f'eds {path}: cannot be read: {exc}') from exc
        self._lock = threading.RLock()
        self._changed = threading.Condition(self._lock)
        # Drive state (under the lock).
        self._state = 'not_ready'
        self._controlword = 0
        self._mode = 0
        self._target = 0
        self._position = 0
        self._velocity = 0
        self._current = 0
        self._torque = 0
        self._error_code = 0
        self._error_register = 0
        self._fault_cause: int | None = None
        self._muted = False
        self._heartbeat_stopped = False
        self._pdo_stopped = False
        self._pdo_dirty = True
        self._tpdo_due: dict[int, float] = {}
        # Heartbeat consumer (0x1016:01): the node watched (0: none), its time, the last
        # heartbeat (None: waiting for the first), a loss standing until the next one.
        self._consumer_node = 0
        self._consumer_time_s = 0.0
        self._consumer_cob: int | None = None
        self._consumer_last: float | None = None
        self._consumer_lost = False
        self._quick_stopped_for_host = False
        self.heartbeat_errors = 0
        self.rpdo_count = 0
        self.tpdo_count = 0
        self.emcy_sent: list[int] = []
        self._network = canopen.Network(bus)
        self._network.NOTIFIER_CYCLE = 0.1   # so disconnect() is prompt
        self._node = canopen.LocalNode(node_id, od)
        self._network[node_id] = self._node
        self._node.add_read_callback(self._on_read)
        self._node.add_write_callback(self._on_write)
        for pdo_map in _maps(self._node.rpdo).values():
            pdo_map.add_callback(self._on_rpdo)
        for sub, value in ((1, identity.vendor_id), (2, identity.product_code),
                           (3, identity.revision), (4, identity.serial)):
            self._node.set_data(cia402.IDENTITY, sub, struct.pack('<I', value & 0xFFFFFFFF))
        self._rated_current_ma = self._od_number(0x6075, 0)
        self._rated_torque_mnm = self._od_number(0x6076, 0)
        if cia402.CONSUMER_HEARTBEAT in od:
            self._set_consumer(self._od_number(cia402.CONSUMER_HEARTBEAT, 1))
        self._stop = threading.Event()
        self._timer: threading.Thread | None = None
        self._started = False
        self._stopped = False

    # -- life cycle -------------------------------------------------------------------

    def start(self) -> SimulatedCia402Drive:
        """Connect to the bus, boot (boot-up message, pre-operational, heartbeat if 0x1017 is
        set), go to switch on disabled and start the TPDO timer."""
        if self._started:
            return self
        self._started = True
        self._network.subscribe(0, self._on_nmt)   # after the NMT slave's own handler
        self._network.connect()
        with self._lock:
            self._node.nmt.send_command(0x81)      # reset: sends the boot-up message
            self._node.nmt.send_command(0x80)      # pre-operational, heartbeat starts
            self._reload_pdos()
            self._set_state('switch_on_disabled')
        self._timer = threading.Thread(target=self._run_timer, name='sim-cia402-tpdo',
                                       daemon=True)
        self._timer.start()
        return self

    def stop(self) -> None:
        """Stop the timers and leave the bus (shutting it down); safe twice."""
        if self._stopped:
            return
        self._stopped = True
        self._stop.set()
        if self._timer is not None:
            self._timer.join(timeout=5.0)
        with self._lock:
            self._node.nmt.stop_heartbeat()
        try:
            self._network.disconnect()
        except Exception as exc:   # a bus that failed earlier still gets shut down
            _LOG.warning('simulated drive %d: disconnect: %s', self.node_id, exc)

    def __enter__(self) -> SimulatedCia402Drive:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- coupling API (the rig's side) ------------------------------------------------

    @property
    def state(self) -> str:
        with self._lock:
            return self._state

    @property
    def controlword(self) -> int:
        with self._lock:
            return self._controlword

    @property
    def mode_of_operation(self) -> int:
        with self._lock:
            return self._mode

    @property
    def target_velocity_units(self) -> int:
        with self._lock:
            return self._target

    @property
    def nmt_state(self) -> str:
        return str(self._node.nmt.state)

    @property
    def consumer(self) -> tuple[int, float]:
        """The heartbeat consumer's (node id, time in s); (0, 0.0) when off."""
        with self._lock:
            return self._consumer_node, self._consumer_time_s

    @property
    def host_heartbeat_lost(self) -> bool:
        """A heartbeat error stands: none from the watched node since it was lost."""
        with self._lock:
            return self._consumer_lost

    def read_object(self, index: int, subindex: int = 0, signed: bool = False) -> int:
        """An object's value as the drive holds it (what the host configured), for tests."""
        with self._lock:
            data = self._node.get_data(index, subindex)
        return int.from_bytes(data, 'little', signed=signed)

    def write_object(self, index: int, subindex: int, value: int) -> None:
        """Write an object as an SDO download would (the same checks and reactions; an
        SdoAbortedError where the drive would abort), for tests."""
        entry = self._node.object_dictionary[index]
        var = entry if isinstance(entry, ODVariable) else entry[subindex]
        signed = var.data_type in (0x02, 0x03, 0x04)   # INTEGER8/16/32
        data = value.to_bytes(len(var) // 8, 'little', signed=signed)
        with self._lock:
            self._node.set_data(index, subindex, data, check_writable=True)

    def commanded_speed_rad_s(self) -> float:
        """The speed the motor is told to run at: the target velocity in rad/s in operation
        enabled and profile velocity mode, 0 in every other state (quick stop included)."""
        with self._lock:
            if self._state != 'operation_enabled' or \
                    self._mode != cia402.PROFILE_VELOCITY_MODE:
                return 0.0
            return self._target / self.velocity_units_per_rad_s

    def set_feedback(self, position_rad: float, velocity_rad_s: float,
                     current_a: float | None = None, torque_nm: float | None = None) -> None:
        """The motor's measured state (SI), reported in the drive's units in the TPDOs:
        position wraps as a 32-bit counter does, velocity and current/torque saturate."""
        values = (position_rad, velocity_rad_s, current_a or 0.0, torque_nm or 0.0)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f'set_feedback: non-finite value in {values}')
        with self._lock:
            self._position = _wrap_int32(round(position_rad * self.counts_per_rev
                                               / (2.0 * math.pi)))
            self._velocity = _clamp(round(velocity_rad_s * self.velocity_units_per_rad_s),
                                    _INT32)
            if current_a is not None and self._rated_current_ma:
                self._current = _clamp(round(current_a * 1e6 / self._rated_current_ma),
                                       _INT16)
            if torque_nm is not None and self._rated_torque_mnm:
                self._torque = _clamp(round(torque_nm * 1e6 / self._rated_torque_mnm),
                                      _INT16)

    def wait_until(self, predicate: Callable[[SimulatedCia402Drive], bool],
                   timeout_s: float) -> bool:
        """Wait (for tests) until ``predicate(self)`` holds, woken by every change of state,
        controlword or target; False at the timeout."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not predicate(self):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._changed.wait(min(remaining, 0.1))
            return True

    # -- fault injection --------------------------------------------------------------

    def inject(self, kind: str, code: int = 0x2310) -> None:
        """'mute': stop answering SDO, heartbeat and PDOs; 'heartbeat_stop'; 'pdo_stop'
        (no TPDOs); 'fault': go to fault through fault reaction active and send EMCY
        ``code`` (default 0x2310, continuous over-current), latched until the cause is
        cleared and the host resets it."""
        if kind not in INJECTIONS:
            raise ValueError(f'inject({kind!r}): one of {", ".join(INJECTIONS)}')
        with self._lock:
            if kind == 'mute':
                if not self._muted:
                    self._muted = True
                    self._network.unsubscribe(self._node.sdo.rx_cobid,
                                              self._node.sdo.on_request)
                    self._node.nmt.stop_heartbeat()
            elif kind == 'heartbeat_stop':
                self._heartbeat_stopped = True
                self._node.nmt.stop_heartbeat()
            elif kind == 'pdo_stop':
                self._pdo_stopped = True
            else:
                self._raise_fault(code)

    def clear(self) -> None:
        """Remove every injection: answers again, heartbeat and PDOs resume, a fault's cause
        is gone (the drive stays in fault until the host's fault reset). A lost host stays lost
        until its next heartbeat."""
        with self._lock:
            if self._muted:
                self._muted = False
                self._network.subscribe(self._node.sdo.rx_cobid, self._node.sdo.on_request)
            self._heartbeat_stopped = False
            self._pdo_stopped = False
            self._fault_cause = None
            self._node.nmt.start_heartbeat(self._od_number(cia402.PRODUCER_HEARTBEAT, 0))
            self._changed.notify_all()

    # -- TPDOs ------------------------------------------------------------------------

    def publish(self, now_ns: int | None = None, only_index: int | None = None) -> int:
        """Send every enabled event-driven TPDO now (those mapping ``only_index`` if given),
        in NMT operational and not stopped or muted; returns how many were sent.
        ``now_ns`` is accepted for a caller's tick and not used (the drive's timers are its
        own)."""
        del now_ns
        with self._lock:
            if self._pdo_dirty and self._node.nmt.state == 'OPERATIONAL':
                self._reload_pdos()
            numbers = [n for n, m in _maps(self._node.tpdo).items()
                       if only_index is None or any(v.index == only_index for v in m.map)]
            return self._send_tpdos(numbers)

    def _event_timer_s(self, number: int) -> float:
        if self.tpdo_period_s is not None:
            return self.tpdo_period_s
        try:
            ms = self._od_number(0x1800 + number - 1, 5)
        except KeyError:
            ms = 0
        return ms / 1000.0 if ms > 0 else math.inf

    def _run_timer(self) -> None:
        """Send each TPDO when its event timer runs out; check the heartbeat consumer."""
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                due = [n for n in _maps(self._node.tpdo) if self._tpdo_due.get(n, 0.0) <= now]
                for number in due:
                    self._tpdo_due[number] = now + self._event_timer_s(number)
                if due:
                    self._send_tpdos(due)
                next_due = min(self._tpdo_due.values(), default=now + _MAX_TIMER_WAIT_S)
                next_due = min(next_due, self._check_consumer(time.monotonic()))
            self._stop.wait(max(0.001, min(next_due - time.monotonic(), _MAX_TIMER_WAIT_S)))

    # -- heartbeat consumer (lock held) -----------------------------------------------

    def _set_consumer(self, entry: int) -> None:
        """Take a 0x1016:01 value: watch that node (re-subscribed), monitoring anew."""
        node, time_ms = cia402.decode_consumer_heartbeat(entry)
        if self._consumer_cob is not None:
            self._network.unsubscribe(self._consumer_cob, self._on_host_heartbeat)
            self._consumer_cob = None
        self._consumer_node, self._consumer_time_s = (node, time_ms / 1000.0) \
            if node and time_ms else (0, 0.0)
        self._consumer_last = None
        if self._consumer_node:
            self._consumer_cob = cia402.HEARTBEAT_COB_BASE + self._consumer_node
            self._network.subscribe(self._consumer_cob, self._on_host_heartbeat)

    def _check_consumer(self, now: float) -> float:
        """A heartbeat error if the watched node's is overdue; when to look again."""
        if not self._consumer_time_s or self._consumer_last is None or self._stopped:
            return math.inf
        deadline = self._consumer_last + self._consumer_time_s
        if now <= deadline:
            return deadline
        self._consumer_last = None           # monitoring restarts with the next heartbeat
        self._consumer_lost = True
        self.heartbeat_errors += 1
        _LOG.warning('simulated drive %d: heartbeat of node %d lost (none for %.3f s)',
                     self.node_id, self._consumer_node, now - deadline + self._consumer_time_s)
        self._react_to_lost_host()
        return math.inf

    def _react_to_lost_host(self) -> None:
        """EMCY 0x8130 and the reaction 0x6007 names (see the module)."""
        code = cia402.EMCY_HEARTBEAT_ERROR
        option = self._od_number(cia402.ABORT_CONNECTION_OPTION, 0, signed=True) \
            if cia402.ABORT_CONNECTION_OPTION in self._node.object_dictionary \
            else cia402.ABORT_FAULT
        if option == cia402.ABORT_FAULT or option < 0 or option > cia402.ABORT_QUICK_STOP:
            if self._state in cia402.FAULT_STATES:   # already in fault: its cause stays
                self._send_emcy(code)
            else:
                self._raise_fault(code)
            return
        self._error_code = code
        self._error_register = error_register_for(code)
        self._send_emcy(code)
        if option == cia402.ABORT_DISABLE_VOLTAGE:
            self._set_state(cia402.device_transition(self._state, cia402.CW_DISABLE_VOLTAGE))
        elif option == cia402.ABORT_QUICK_STOP:
            state = cia402.device_transition(self._state, cia402.CW_QUICK_STOP)
            self._quick_stopped_for_host = state == 'quick_stop_active'
            self._set_state(state)

    def _on_host_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            if self._muted or self._stopped or \
                    can_id != cia402.HEARTBEAT_COB_BASE + self._consumer_node:
                return
            self._consumer_last = time.monotonic()
            if not self._consumer_lost:
                return
            self._consumer_lost = False
            _LOG.info('simulated drive %d: heartbeat of node %d back', self.node_id,
                      self._consumer_node)
            if self._fault_cause == cia402.EMCY_HEARTBEAT_ERROR:
                self._fault_cause = None         # the host's fault reset succeeds now
            elif self._state not in cia402.FAULT_STATES and \
                    self._error_code == cia402.EMCY_HEARTBEAT_ERROR:
                self._error_code = 0
                self._error_register = 0
                self._send_emcy(0x0000)
            self._changed.notify_all()

    def _send_tpdos(self, numbers: list[int]) -> int:
        """Fill and send the given TPDOs (lock held); each restarts its event timer."""
        if self._muted or self._pdo_stopped or self._stopped or \
                self._node.nmt.state != 'OPERATIONAL':
            return 0
        if self._pdo_dirty:
            self._reload_pdos()
        sent = 0
        for number in numbers:
            pdo_map = _maps(self._node.tpdo).get(number)
            if pdo_map is None or not pdo_map.enabled or not pdo_map.map or \
                    (pdo_map.trans_type is not None and pdo_map.trans_type < 254):
                continue
            try:
                for var in pdo_map.map:
                    if var.index and var.length:
                        var.set_data(self._node.get_data(var.index, var.subindex))
                pdo_map.transmit()
            except Exception as exc:   # a bus error must not kill the callers' threads
                _LOG.warning('simulated drive %d: TPDO%d not sent: %s',
                             self.node_id, number, exc)
                continue
            self._tpdo_due[number] = time.monotonic() + self._event_timer_s(number)
            sent += 1
        self.tpdo_count += sent
        return sent

    def _reload_pdos(self) -> None:
        """Take the PDO configuration the master wrote (0x1400-0x1BFF) into the maps."""
        self._pdo_dirty = False
        for pdo_map in (*_maps(self._node.rpdo).values(), *_maps(self._node.tpdo).values()):
            self._unsubscribe_map(pdo_map)
            try:
                pdo_map.read()
            except Exception as exc:
                _LOG.warning('simulated drive %d: PDO configuration unusable: %s',
                             self.node_id, exc)
                pdo_map.enabled = False
        for pdo_map in _maps(self._node.tpdo).values():
            self._unsubscribe_map(pdo_map)   # our own TPDOs are not for us
        self._tpdo_due = {}

    def _unsubscribe_map(self, pdo_map: PdoMap) -> None:
        callbacks = self._network.subscribers.get(pdo_map.cob_id or -1, [])
        if pdo_map.on_message in callbacks:
            self._network.unsubscribe(pdo_map.cob_id, pdo_map.on_message)

    # -- canopen callbacks (Notifier thread) ------------------------------------------

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        with self._lock:
            live = {
                cia402.STATUSWORD: cia402.encode_statusword(self._state, cia402.SW_REMOTE),
                cia402.CONTROLWORD: self._controlword,
                cia402.MODES_OF_OPERATION: self._mode,
                cia402.MODES_DISPLAY: self._mode,
                cia402.TARGET_VELOCITY: self._target,
                cia402.POSITION_ACTUAL: self._position,
                cia402.VELOCITY_ACTUAL: self._velocity,
                cia402.CURRENT_ACTUAL: self._current,
                cia402.TORQUE_ACTUAL: self._torque,
                cia402.ERROR_CODE: self._error_code,
                cia402.ERROR_REGISTER: self._error_register,
            }
            return live.get(index)

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        with self._lock:
            if index == cia402.CONTROLWORD:
                self._apply_controlword(int.from_bytes(data[:2], 'little'))
            elif index == cia402.MODES_OF_OPERATION:
                mode = int.from_bytes(data[:1], 'little', signed=True)
                if mode not in (0, cia402.PROFILE_VELOCITY_MODE):
                    raise SdoAbortedError(ABORT_VALUE_RANGE)
                if self._state == 'operation_enabled' and mode != self._mode:
                    raise SdoAbortedError(ABORT_NOT_NOW)
                self._mode = mode
            elif index == cia402.TARGET_VELOCITY:
                self._target = int.from_bytes(data[:4], 'little', signed=True)
            elif index == cia402.CONSUMER_HEARTBEAT and subindex == 1:
                entry = int.from_bytes(data[:4], 'little')
                node, time_ms = cia402.decode_consumer_heartbeat(entry)
                if time_ms and node in (0, self.node_id) or node > 127:
                    raise SdoAbortedError(ABORT_VALUE_RANGE)
                self._set_consumer(entry)
            elif 0x1400 <= index <= 0x1BFF:
                self._pdo_dirty = True
            self._changed.notify_all()

    def _on_rpdo(self, pdo_map: PdoMap) -> None:
        with self._lock:
            if self._muted or self._node.nmt.state != 'OPERATIONAL':
                return
            self.rpdo_count += 1
            try:
                for var in pdo_map.map:
                    if var.index and var.length:
                        self._node.set_data(var.index, var.subindex, var.get_data(),
                                            check_writable=True)
            except Exception as exc:   # a frame that does not fit the mapping
                _LOG.warning('simulated drive %d: RPDO ignored: %s', self.node_id, exc)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            if self._muted:
                return
            if self._node.nmt.state == 'OPERATIONAL' and self._pdo_dirty:
                self._reload_pdos()
            if self._heartbeat_stopped:
                self._node.nmt.stop_heartbeat()

    # -- state machine (lock held) ----------------------------------------------------

    def _apply_controlword(self, word: int) -> None:
        previous, self._controlword = self._controlword, word
        if self._state == 'fault' and cia402.is_fault_reset_edge(previous, word):
            if self._fault_cause is not None:
                self._send_emcy(self._fault_cause)   # still there: the reset fails
                return
            self._error_code = 0
            self._error_register = 0
            self._send_emcy(0x0000)                  # error reset
        state = cia402.device_transition(self._state, word, previous)
        if self._quick_stopped_for_host and state == 'operation_enabled':
            return   # back from a lost host's quick stop only through switch on disabled
        self._set_state(state)

    def _raise_fault(self, code: int) -> None:
        self._fault_cause = code & 0xFFFF
        self._error_code = self._fault_cause
        self._error_register = error_register_for(self._fault_cause)
        self._set_state('fault_reaction_active')
        self._send_emcy(self._fault_cause)
        self._set_state('fault')

    def _send_emcy(self, code: int) -> None:
        if self._muted:
            return
        try:
            self._node.emcy.send(code, self._error_register if code else 0)
            self.emcy_sent.append(code)
        except Exception as exc:
            _LOG.warning('simulated drive %d: EMCY 0x%04X not sent: %s',
                         self.node_id, code, exc)

    def _set_state(self, state: str) -> None:
        if state == self._state:
            return
        self._state = state
        if state != 'quick_stop_active':
            self._quick_stopped_for_host = False
        self._changed.notify_all()
        self.publish(only_index=cia402.STATUSWORD)   # change of state: send it now

    def _od_number(self, index: int, subindex: int, signed: bool = False) -> int:
        try:
            return int.from_bytes(self._node.get_data(index, subindex), 'little',
                                  signed=signed)
        except SdoAbortedError:
            return 0
