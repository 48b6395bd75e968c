"""The analog motor drive: a +-10 V velocity command on an IIO DAC channel, an enable line,
an optional fault (or drive-ready) input, and feedback from an encoder count or from the
piston's LVDT through the ball screw. Implements :class:`~his_control.io.drive.MotorDrive`.

No ROS and no clock: every call takes ``now_ns`` (the caller's monotonic nanoseconds).
States are 'disabled', 'enabled' and 'fault' (latched until :meth:`AnalogDrive.fault_reset`).
"Zero" below is the zero-speed command, ``zero_trim_v`` (0 V on an untrimmed drive).
"""
from __future__ import annotations

from typing import Callable

import math
from dataclasses import dataclass

from his_control.core.errors import ConfigError, HisControlError
from his_control.core.params import Params, param
from his_control.core.units import NS
from his_control.io.drive import DriveError, DriveFeedback, DriveIdentity
from his_control.io.iio import IioReader
from his_control.io.iio_out import CounterReader, DigitalInput, EnableLine, IioDacWriter

FEEDBACK_SOURCES = ('counter', 'lvdt')
ENABLE_KINDS = ('gpio', 'dac')
_RPM = 2.0 * math.pi / 60.0      # rad/s per rpm


@dataclass(frozen=True)
class AnalogDriveConfig(Params):
    """One analog drive's wiring and units; paths are sysfs paths (a folder for an IIO
    device, a file for a count or a line). Every value is checked on creation."""

    dac_device_dir: str = param('', 'IIO device folder of the velocity command DAC, e.g. '
                                '/sys/bus/iio/devices/iio:device1')
    dac_channel: int = param(0, 'DAC channel K of the command (out_voltage<K>_raw)',
                             lo=0, hi=255)
    dac_bits: int = param(16, 'DAC resolution: codes are clamped to its range', lo=1, hi=32)
    dac_signed: bool = param(False, 'DAC codes are two\'s complement (else 0..2^bits-1)')
    rpm_per_volt: float = param(300.0, 'drive gain: motor rpm per volt of command (negative '
                                'reverses); used when volts_per_rad_s is 0',
                                lo=-1e6, hi=1e6)
    volts_per_rad_s: float = param(0.0, 'drive gain as volts per rad/s of motor speed '
                                   '(0: use rpm_per_volt)', lo=-1e3, hi=1e3)
    zero_trim_v: float = param(0.0, 'command at zero speed (the drive input\'s offset)',
                               lo=-1.0, hi=1.0)
    command_limit_v: float = param(10.0, 'the command voltage never leaves +/- this',
                                   lo=0.0, lo_open=True, hi=10.0)
    feedback: str = param('counter', 'counter: an encoder count; lvdt: the piston\'s LVDT '
                          'through the ball screw', choices=FEEDBACK_SOURCES)
    counter_path: str = param('', 'counter: .../counterX/countY/count or an IIO '
                              'in_countN_raw')
    counter_modulus: int = param(0, 'counter: codes per wrap of the count (0: ceiling+1 from '
                                 'the counter subsystem, or no wrap)', lo=0)
    counts_per_rev: float = param(4096.0, 'counter: counts per motor revolution (after '
                                  'quadrature; negative reverses)', lo=-1e9, hi=1e9)
    lvdt_device_dir: str = param('', 'lvdt: IIO ADC device folder of the piston LVDT')
    lvdt_channel: int = param(0, 'lvdt: ADC channel (in_voltage<K>_raw)', lo=0, hi=255)
    lvdt_m_per_v: float = param(0.01, 'lvdt: piston metres per volt (negative reverses)',
                                lo=-1e3, hi=1e3)
    lvdt_offset_v: float = param(0.0, 'lvdt: LVDT output at the piston\'s centre',
                                 lo=-100.0, hi=100.0)
    lead_m_per_rev: float = param(0.005, 'lvdt: ball screw lead (piston travel per motor '
                                  'revolution)', lo=0.0, lo_open=True, hi=1.0)
    speed_filter_tau_s: float = param(0.005, 'time constant of the first-order filter on '
                                      'the differenced speed (0: none)', lo=0.0, hi=1.0)
    feedback_timeout_s: float = param(0.05, 'feedback reads may fail this long before poll '
                                      'reports it (0: every failed read)', lo=0.0, hi=10.0)
    enable: str = param('gpio', 'gpio: a 0/1 file (enable_path); dac: a DAC channel driven '
                        'to enable_on_v', choices=ENABLE_KINDS)
    enable_path: str = param('', 'gpio: the enable line\'s value file, e.g. '
                             '/sys/class/gpio/gpio17/value')
    enable_active_low: bool = param(False, 'gpio: the line is on when it reads 0')
    enable_dac_device_dir: str = param('', 'dac: IIO device folder of the enable channel '
                                       '(empty: the command DAC\'s)')
    enable_dac_channel: int = param(1, 'dac: DAC channel of the enable', lo=0, hi=255)
    enable_on_v: float = param(5.0, 'dac: the enable\'s on-voltage (off is 0 V)',
                               lo=-10.0, hi=10.0)
    fault_path: str = param('', 'a fault (or drive-ready) input\'s 0/1 file (empty: none)')
    fault_active_low: bool = param(False, 'the fault input is active when it reads 0 (a '
                                   'drive-ready output)')

    def check(self) -> None:
        if not self.dac_device_dir:
            raise ConfigError('dac_device_dir is empty: the command DAC\'s IIO folder is needed')
        if (self.volts_per_rad_s == 0.0) == (self.rpm_per_volt == 0.0):
            raise ConfigError(f'volts_per_rad_s={self.volts_per_rad_s}, rpm_per_volt='
                              f'{self.rpm_per_volt}: give exactly one drive gain (the other 0)')
        if abs(self.zero_trim_v) >= self.command_limit_v:
            raise ConfigError(f'zero_trim_v={self.zero_trim_v}: must lie inside '
                              f'+/- command_limit_v={self.command_limit_v}')
        if self.feedback == 'counter':
            if not self.counter_path:
                raise ConfigError('feedback=counter needs counter_path')
            if self.counts_per_rev == 0.0:
                raise ConfigError('counts_per_rev=0.0: needs the encoder\'s counts per rev')
        else:
            if not self.lvdt_device_dir:
                raise ConfigError('feedback=lvdt needs lvdt_device_dir')
            if self.lvdt_m_per_v == 0.0:
                raise ConfigError('lvdt_m_per_v=0.0: needs the LVDT\'s metres per volt')
        if self.enable == 'gpio':
            if not self.enable_path:
                raise ConfigError('enable=gpio needs enable_path')
        else:
            same_dir = self.enable_dac_device_dir in ('', self.dac_device_dir)
            if same_dir and self.enable_dac_channel == self.dac_channel:
                raise ConfigError(f'enable_dac_channel={self.enable_dac_channel} is the '
                                  f'command\'s own channel')
            if abs(self.enable_on_v) < 1.0:
                raise ConfigError(f'enable_on_v={self.enable_on_v}: too close to off (0 V)')

    @property
    def gain_v_per_rad_s(self) -> float:
        """Command volts per rad/s of motor speed, from whichever gain is given."""
        if self.volts_per_rad_s != 0.0:
            return self.volts_per_rad_s
        return 1.0 / (self.rpm_per_volt * _RPM)


class AnalogDrive:
    """A motor drive with an analog velocity input (see the module and
    :class:`AnalogDriveConfig`). Construction only keeps the checked configuration; ``open``
    touches the files. Nothing is held open between calls.

    Feedback speed is the position differenced between successive good polls over
    ``now_ns``, through a first-order filter (``speed_filter_tau_s``); a poll whose read
    fails holds the last position and speed, and is a problem once reads have failed for
    longer than ``feedback_timeout_s``. The feedback's ``stamp_ns`` is its last good read.
    """

    def __init__(self, config: AnalogDriveConfig) -> None:
        self.config = config
        self.state = 'disabled'
        self._dac: IioDacWriter | None = None
        self._enable: EnableLine | None = None
        self._fault: DigitalInput | None = None
        self._counter: CounterReader | None = None
        self._lvdt: IioReader | None = None
        self._open = False
        self.last_command_v = 0.0
        self.read_errors = 0
        self._clamped = 0
        self._write_problem: str | None = None
        self._fault_read_error = ''
        self._read_problem: str | None = None
        self._good_ns = 0
        self._prev_ns: int | None = None
        self._position = 0.0
        self._speed = 0.0

    # --- MotorDrive -----------------------------------------------------------------------
    def open(self, now_ns: int) -> DriveIdentity:
        """Check every path, command zero, power up the DAC, drive the enable low, take a
        first feedback reading; DriveError naming the path that is missing or unusable."""
        c = self.config
        dac = IioDacWriter(c.dac_device_dir, c.dac_channel, bits=c.dac_bits,
                           signed=c.dac_signed, min_v=-c.command_limit_v,
                           max_v=c.command_limit_v)
        dac.write_volts(c.zero_trim_v)
        dac.set_powerdown(False)
        if c.enable == 'gpio':
            enable = EnableLine(c.enable_path, active_low=c.enable_active_low)
        else:
            enable_dac = IioDacWriter(c.enable_dac_device_dir or c.dac_device_dir,
                                      c.enable_dac_channel, bits=c.dac_bits,
                                      signed=c.dac_signed)
            enable_dac.set_powerdown(False)
            enable = EnableLine.on_dac(enable_dac, c.enable_on_v)
        enable.set(False)
        fault = DigitalInput(c.fault_path, active_low=c.fault_active_low) \
            if c.fault_path else None
        if c.feedback == 'counter':
            self._counter = CounterReader(c.counter_path, modulus=c.counter_modulus)
            feedback_source = self._counter.source
        else:
            try:
                self._lvdt = IioReader(c.lvdt_device_dir, c.lvdt_channel)
            except ConfigError as exc:
                raise DriveError(f'lvdt feedback: {exc}') from None
            feedback_source = self._lvdt.source
        self._dac, self._enable, self._fault = dac, enable, fault
        try:
            self._position = self._read_position()
        except HisControlError as exc:
            raise DriveError(f'feedback: first reading failed: {exc}') from None
        self._good_ns = now_ns
        self._prev_ns = now_ns
        self._speed = 0.0
        self._open = True
        self.state = 'disabled'
        self._write_problem = self._read_problem = None
        self.last_command_v = c.zero_trim_v
        if fault is not None and self._fault_active() is True:
            self.state = 'fault'
        values = {'dac': dac.source, 'dac_scale_mv': repr(dac.scale_mv),
                  'dac_offset': repr(dac.offset), 'enable': enable.source,
                  'feedback': feedback_source, 'fault': fault.path.as_posix() if fault else ''}
        return DriveIdentity(f'analog drive: command {dac.source}, feedback '
                             f'{feedback_source}', values)

    def enable(self, now_ns: int, timeout_s: float) -> None:
        """Command zero, then raise the enable line (checked by read back). Refused in
        fault or with the fault input active. No handshake: nothing waits on timeout_s."""
        self._require_open()
        if not timeout_s >= 0.0:
            raise ConfigError(f'enable timeout_s={timeout_s}: must be >= 0')
        if self.state == 'fault':
            raise DriveError('analog drive: in fault; clear it with fault_reset first')
        active = self._fault_active()
        if active is None:
            raise DriveError(f'analog drive: fault input unreadable: {self._fault_read_error}')
        if active:
            self._enter_fault()
            raise DriveError(f'analog drive: fault input {self.config.fault_path} is active')
        self._write_command(self.config.zero_trim_v)
        assert self._enable is not None
        self._enable.set(True)
        self.state = 'enabled'

    def set_velocity(self, rad_s: float, now_ns: int) -> None:
        """Write the command voltage for ``rad_s`` (clamped to +/- command_limit_v). Zero is
        always accepted; anything else only while enabled. DriveError if the write fails
        (poll then reports it until a write succeeds)."""
        self._require_open()
        if not math.isfinite(rad_s):
            raise DriveError(f'analog drive: refusing a velocity of {rad_s} rad/s')
        if rad_s != 0.0 and self.state != 'enabled':
            raise DriveError(f'analog drive: is {self.state!r}, cannot command {rad_s} rad/s '
                             f'(enable first)')
        c = self.config
        limit = c.command_limit_v
        wanted = rad_s * c.gain_v_per_rad_s + c.zero_trim_v
        volts = min(max(wanted, -limit), limit)
        assert self._dac is not None
        dac_clamps = self._dac.clamped
        self._write_command(volts)
        if volts != wanted or self._dac.clamped != dac_clamps:
            self._clamped += 1

    def quick_stop(self, now_ns: int) -> None:
        """Command zero, then drive the enable low; both are tried, DriveError after if
        either failed."""
        self._stop()

    def disable(self, now_ns: int) -> None:
        """Command zero and drive the enable low (the same as quick_stop for this drive)."""
        self._stop()

    def fault_reset(self, now_ns: int, timeout_s: float) -> None:
        """Clear a latched fault once the fault input is inactive (to 'disabled'); DriveError
        while it is still active or unreadable. Nothing to do when not in fault."""
        self._require_open()
        if self.state != 'fault':
            return
        active = self._fault_active()
        if active is None:
            raise DriveError(f'analog drive: fault input unreadable: {self._fault_read_error}')
        if active:
            raise DriveError(f'analog drive: fault input {self.config.fault_path} still active')
        self.state = 'disabled'

    def poll(self, now_ns: int) -> DriveFeedback:
        """Read the feedback and the fault input; ``problems`` for a failed command write,
        feedback failing longer than the timeout, an active or unreadable fault input, a
        latched fault, an enable line that does not read on while enabled."""
        self._require_open()
        problems: list[str] = []
        self._update_feedback(now_ns)
        if self._read_problem is not None:
            failing_s = (now_ns - self._good_ns) / NS
            if failing_s > self.config.feedback_timeout_s:
                problems.append(f'feedback stale: no good reading for {failing_s:.3f} s '
                                f'(timeout {self.config.feedback_timeout_s} s): '
                                f'{self._read_problem}')
        if self._write_problem is not None:
            problems.append(f'command write failed: {self._write_problem}')
        active = self._fault_active()
        if active is None:
            problems.append(f'fault input unreadable: {self._fault_read_error}')
        elif active:
            if self.state != 'fault':
                self._enter_fault()
            problems.append(f'fault input {self.config.fault_path} active')
        elif self.state == 'fault':
            problems.append('drive fault latched: fault_reset to clear it')
        if self.state == 'enabled':
            assert self._enable is not None
            try:
                if not self._enable.read():
                    problems.append(f'enable line {self._enable.source} reads off')
            except DriveError as exc:
                problems.append(str(exc))
        return DriveFeedback(stamp_ns=self._good_ns, position_rad=self._position,
                             velocity_rad_s=self._speed, state=self.state,
                             problems=tuple(problems))

    def set_listener(self, listener: Callable[[], None] | None) -> None:
        """An analog drive is only polled: the listener is never called."""

    def close(self) -> None:
        """Command zero and drive the enable low, best effort (never raises); safe twice."""
        if not self._open:
            return
        try:
            self._stop()
        except DriveError:
            pass
        self._open = False

    # --- counters for diagnostics ---------------------------------------------------------
    @property
    def write_errors(self) -> int:
        """Failed writes of the command and the enable line."""
        dac = self._dac.write_errors if self._dac is not None else 0
        return dac + (self._enable.write_errors if self._enable is not None else 0)

    @property
    def clamped(self) -> int:
        """Velocity commands clamped to the command limit or the DAC's code range."""
        return self._clamped

    # --- internals ------------------------------------------------------------------------
    def _require_open(self) -> None:
        if not self._open:
            raise DriveError('analog drive: not open (call open first)')

    def _write_command(self, volts: float) -> None:
        assert self._dac is not None
        try:
            self.last_command_v = self._dac.write_volts(volts)
        except DriveError as exc:
            self._write_problem = str(exc)
            raise
        self._write_problem = None

    def _stop(self) -> None:
        self._require_open()
        errors: list[str] = []
        try:
            self._write_command(self.config.zero_trim_v)
        except DriveError as exc:
            errors.append(str(exc))
        assert self._enable is not None
        try:
            self._enable.set(False)
        except DriveError as exc:
            errors.append(str(exc))
        if self.state != 'fault':
            self.state = 'disabled'
        if errors:
            raise DriveError('analog drive: stop incomplete: ' + '; '.join(errors))

    def _enter_fault(self) -> None:
        """Latch the fault and take the motor's command away (best effort)."""
        self.state = 'fault'
        try:
            self._stop()
        except DriveError:
            pass

    def _fault_active(self) -> bool | None:
        """Whether the fault input is active (False without one; None if unreadable)."""
        if self._fault is None:
            return False
        try:
            return self._fault.read()
        except HisControlError as exc:
            self._fault_read_error = str(exc)
            return None

    def _read_position(self) -> float:
        c = self.config
        if self._counter is not None:
            return self._counter.read_counts() / c.counts_per_rev * 2.0 * math.pi
        assert self._lvdt is not None
        x_m = (self._lvdt.read_volts() - c.lvdt_offset_v) * c.lvdt_m_per_v
        return lvdt_to_motor_rad(x_m, c.lead_m_per_rev)

    def _update_feedback(self, now_ns: int) -> None:
        try:
            position = self._read_position()
        except HisControlError as exc:
            self.read_errors += 1
            self._read_problem = str(exc)
            return
        self._read_problem = None
        self._good_ns = now_ns
        prev_ns = self._prev_ns
        if prev_ns is not None and now_ns <= prev_ns:
            self._position = position
            return
        if prev_ns is not None:
            dt = (now_ns - prev_ns) / NS
            raw_speed = (position - self._position) / dt
            tau = self.config.speed_filter_tau_s
            alpha = dt / (tau + dt)
            self._speed += alpha * (raw_speed - self._speed)
        self._position = position
        self._prev_ns = now_ns


def lvdt_to_motor_rad(x_m: float, lead_m_per_rev: float) -> float:
    """The motor angle that puts the piston at ``x_m`` through a ball screw of the given
    lead: one revolution (2 pi rad) per lead."""
    return x_m / lead_m_per_rev * 2.0 * math.pi
