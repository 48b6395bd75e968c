"""Linux sysfs outputs and counters: an IIO DAC voltage channel, an encoder count, digital
lines. No ROS, no clock, no file held open between calls.

Per the IIO sysfs ABI (Documentation/ABI/testing/sysfs-bus-iio) an output channel is
``out_voltage<K>_raw`` with ``out_voltage<K>_scale`` (or the device-wide
``out_voltage_scale``, millivolts per LSB) and the optional ``out_voltage<K>_offset`` (or
``out_voltage_offset``): the output is ``(raw + offset) * scale`` mV, so a voltage is
written as ``raw = round(mV / scale - offset)``. ``out_voltage<K>_powerdown`` (``1``: the
output is switched off) is optional. Counts come from the Linux counter subsystem
(``/sys/bus/counter/devices/counterX/countY/count``, with its optional ``ceiling``: the
count runs 0..ceiling and wraps) or from an IIO ``in_count<N>_raw``; a wrapping count is
unwrapped into a running total. Digital lines are files taking ``0``/``1`` (sysfs GPIO
``value``) or a DAC channel driven to an on-voltage.

Errors: a refused argument is a ConfigError; a path that is missing, not writable or not
readable is a :class:`~his_control.io.drive.DriveError` (the drive cannot be used); a
value that cannot be written (NaN, inf) or a reading that cannot be parsed is a SampleError.
"""
from __future__ import annotations

import math
import os
import re
from pathlib import Path

from his_control.core.errors import ConfigError, SampleError
from his_control.io.drive import DriveError
from his_control.io.serial_daq import parse_number

_INT = re.compile(r'[+-]?\d+')
#: The counter subsystem's count folder (``countY``) and IIO's count channel file.
_COUNT_DIR = re.compile(r'count\d+')
_IIO_COUNT = re.compile(r'in_count\d+_raw')


# --- conversions ---------------------------------------------------------------------------
def raw_range(bits: int, signed: bool) -> tuple[int, int]:
    """The codes a ``bits``-wide converter takes: 0..2^bits-1, or two's complement."""
    if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= 32:
        raise ConfigError(f'bits={bits!r}: a converter has 1 to 32 bits')
    if signed:
        return -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    return 0, (1 << bits) - 1


def volts_to_raw(volts: float, scale_mv: float, offset: float = 0.0) -> float:
    """The unrounded code of ``volts`` per the IIO ABI: ``volts * 1000 / scale - offset``."""
    return volts * 1000.0 / scale_mv - offset


def raw_to_volts(raw: float, scale_mv: float, offset: float = 0.0) -> float:
    """The voltage of a code per the IIO ABI: ``(raw + offset) * scale / 1000``."""
    return (raw + offset) * scale_mv / 1000.0


def unwrap_delta(raw: int, last: int, modulus: int) -> int:
    """The signed step from ``last`` to ``raw`` of a count that wraps every ``modulus``
    codes: the shorter way round, in (-modulus/2, modulus/2]. Valid while the count moves
    less than half a turn of the counter between two readings."""
    step = (raw - last) % modulus
    return step - modulus if step > modulus // 2 else step


# --- file helpers --------------------------------------------------------------------------
def write_attribute(path: Path, text: str) -> None:
    """Write one sysfs attribute in one ``write`` (sysfs takes a value per write call);
    O_TRUNC so that a regular file standing in for it never keeps a longer old value's tail.
    Never creates the file: a missing attribute is an error, not a new file."""
    data = text.encode('ascii')
    fd = os.open(path, os.O_WRONLY | os.O_TRUNC)
    try:
        if os.write(fd, data) != len(data):
            raise OSError(f'short write of {text!r}')
    finally:
        os.close(fd)


def read_int(path: Path) -> int:
    """An integer attribute; ValueError or OSError when it is not one."""
    text = path.read_text().strip()
    if not _INT.fullmatch(text):
        raise ValueError(f'not an integer: {text[:40]!r}')
    return int(text)


def _first_existing(d: Path, *names: str) -> Path | None:
    return next((d / n for n in names if (d / n).exists()), None)


def _number_attribute(path: Path) -> float:
    try:
        value = parse_number(path.read_text().strip())
    except (OSError, ValueError) as exc:
        raise DriveError(f'iio: cannot read a number from {path}: {exc}') from None
    return value


def _check_writable(path: Path, what: str) -> None:
    if not path.exists():
        raise DriveError(f'{what}: {path} does not exist')
    if not path.is_file():
        raise DriveError(f'{what}: {path} is not a file')
    if not os.access(path, os.W_OK):
        raise DriveError(f'{what}: {path} is not writable (mode {path.stat().st_mode & 0o777:o}'
                         f', uid {os.geteuid()}: check the udev rule or group)')


# --- DAC -----------------------------------------------------------------------------------
class IioDacWriter:
    """One voltage output channel of a Linux IIO DAC, written through sysfs.

    The voltage is clamped to ``min_v..max_v`` (the drive's input range), then the code to
    the DAC's own range (``bits``, ``signed``); ``clamped`` counts either. Scale and offset
    are read once at construction: restart after changing the DAC's range. Construction
    checks the channel is writable (``os.access`` and a write of its current code, so the
    output does not move).
    """

    def __init__(self, device_dir: str | Path, channel: int, *, bits: int = 16,
                 signed: bool = False, min_v: float = -10.0, max_v: float = 10.0) -> None:
        """Find and check the channel; ConfigError for bad arguments, DriveError naming the
        missing or unwritable file."""
        self.device_dir = Path(device_dir)
        if isinstance(channel, bool) or not isinstance(channel, int) or channel < 0:
            raise ConfigError(f'dac channel={channel!r}: expected an integer >= 0')
        self.channel = channel
        self.raw_min, self.raw_max = raw_range(bits, signed)
        if not (math.isfinite(min_v) and math.isfinite(max_v) and min_v < max_v):
            raise ConfigError(f'dac range {min_v}..{max_v} V: needs finite min_v < max_v')
        self.min_v, self.max_v = float(min_v), float(max_v)
        self.write_errors = 0
        self.clamped = 0
        self.last_raw: int | None = None
        d, k = self.device_dir, channel
        if not d.is_dir():
            raise DriveError(f'iio dac: {d}: no such folder')
        self.raw_path = d / f'out_voltage{k}_raw'
        if not self.raw_path.exists():
            found = sorted(p.name for p in d.glob('out_voltage*_raw'))
            raise DriveError(f'iio dac: {d} has no out_voltage{k}_raw '
                             f'(output channels there: {", ".join(found) or "none"})')
        scale = _first_existing(d, f'out_voltage{k}_scale', 'out_voltage_scale')
        if scale is None:
            raise DriveError(f'iio dac: {d} has no out_voltage{k}_scale nor out_voltage_scale')
        self.scale_mv = _number_attribute(scale)
        if not math.isfinite(self.scale_mv) or self.scale_mv == 0.0:
            raise DriveError(f'iio dac: {scale}: unusable scale {self.scale_mv}')
        offset = _first_existing(d, f'out_voltage{k}_offset', 'out_voltage_offset')
        self.offset = _number_attribute(offset) if offset is not None else 0.0
        if not math.isfinite(self.offset):
            raise DriveError(f'iio dac: {offset}: unusable offset {self.offset}')
        self.powerdown_path = _first_existing(d, f'out_voltage{k}_powerdown',
                                              'out_voltage_powerdown')
        _check_writable(self.raw_path, 'iio dac')
        current = self.read_raw()
        try:
            write_attribute(self.raw_path, str(current))
        except OSError as exc:
            raise DriveError(f'iio dac: {self.raw_path} refuses a write of its own value '
                             f'{current}: {exc}') from None
        self.last_raw = current

    @property
    def source(self) -> str:
        """The file written per command, for diagnostics."""
        return str(self.raw_path)

    def code(self, volts: float) -> int:
        """The code ``volts`` is written as, after both clamps (no write; counts a clamp);
        SampleError for NaN or inf."""
        if not math.isfinite(volts):
            raise SampleError(f'iio dac {self.raw_path}: refusing to write {volts} V')
        v = min(max(volts, self.min_v), self.max_v)
        raw = round(volts_to_raw(v, self.scale_mv, self.offset))
        clipped = min(max(raw, self.raw_min), self.raw_max)
        if v != volts or clipped != raw:
            self.clamped += 1
        return clipped

    def volts_of(self, raw: int) -> float:
        """The output voltage of a code."""
        return raw_to_volts(raw, self.scale_mv, self.offset)

    def write_volts(self, volts: float) -> float:
        """Write a voltage; returns the voltage the code stands for (after clamping and
        quantisation). SampleError for NaN/inf, DriveError (counted) if the write fails."""
        raw = self.code(volts)
        self.write_raw(raw)
        return self.volts_of(raw)

    def write_raw(self, raw: int) -> None:
        """Write a code as it is (in range: ConfigError otherwise); DriveError, counted in
        ``write_errors``, if the file refuses it."""
        if not self.raw_min <= raw <= self.raw_max:
            raise ConfigError(f'iio dac: code {raw} outside {self.raw_min}..{self.raw_max}')
        try:
            write_attribute(self.raw_path, str(raw))
        except OSError as exc:
            self.write_errors += 1
            raise DriveError(f'iio dac: cannot write {raw} to {self.raw_path}: {exc}') from None
        self.last_raw = raw

    def read_raw(self) -> int:
        """The code the channel holds now (read back); DriveError if unreadable."""
        try:
            return read_int(self.raw_path)
        except (OSError, ValueError) as exc:
            raise DriveError(f'iio dac: cannot read back {self.raw_path}: {exc}') from None

    def set_powerdown(self, down: bool) -> None:
        """Switch the output off (``1``) or on (``0``) where the DAC has a powerdown
        attribute; without one, nothing to do. DriveError if the write fails."""
        if self.powerdown_path is None:
            return
        try:
            write_attribute(self.powerdown_path, '1' if down else '0')
        except OSError as exc:
            self.write_errors += 1
            raise DriveError(f'iio dac: cannot write {self.powerdown_path}: {exc}') from None

    @property
    def powered_down(self) -> bool | None:
        """Whether the output is switched off (None: no powerdown attribute, or unreadable)."""
        if self.powerdown_path is None:
            return None
        try:
            return read_int(self.powerdown_path) != 0
        except (OSError, ValueError):
            return None


# --- counter -------------------------------------------------------------------------------
class CounterReader:
    """An encoder count, unwrapped into a running total.

    ``path`` is the counter subsystem's ``countY/count`` (or the ``countY`` folder) or an IIO
    ``in_count<N>_raw``. ``modulus``: the number of codes after which the count wraps; 0
    takes ``ceiling + 1`` from the counter subsystem's ``ceiling`` file when there is one,
    else the count is taken as it is (no unwrap). The first reading starts the total at the
    raw count, so positions are the counter's own, not relative to the start.
    """

    def __init__(self, path: str | Path, *, modulus: int = 0) -> None:
        """Find the count file and its wrap; DriveError if it is missing."""
        p = Path(path)
        if p.is_dir() and _COUNT_DIR.fullmatch(p.name):
            p = p / 'count'
        if not p.is_file():
            raise DriveError(f'counter: {p} does not exist (expected a counter subsystem '
                             f'.../countY/count or an IIO in_countN_raw)')
        self.path = p
        if isinstance(modulus, bool) or not isinstance(modulus, int) or modulus < 0:
            raise ConfigError(f'counter modulus={modulus!r}: expected an integer >= 0')
        if p.name == 'count' and _COUNT_DIR.fullmatch(p.parent.name):
            self.kind = 'counter'
        elif _IIO_COUNT.fullmatch(p.name):
            self.kind = 'iio'
        else:
            raise DriveError(f'counter: {p} is neither a counter subsystem countY/count '
                             f'nor an IIO in_countN_raw')
        self.modulus = modulus
        ceiling = p.parent / 'ceiling'
        if modulus == 0 and self.kind == 'counter' and ceiling.is_file():
            try:
                self.modulus = read_int(ceiling) + 1
            except (OSError, ValueError) as exc:
                raise DriveError(f'counter: cannot read {ceiling}: {exc}') from None
            if self.modulus < 2:
                raise DriveError(f'counter: {ceiling} = {self.modulus - 1}: no range to count')
        self.read_errors = 0
        self._last_raw: int | None = None
        self._total = 0

    @property
    def source(self) -> str:
        """The file read per sample, for diagnostics."""
        return str(self.path)

    def read_raw(self) -> int:
        """The count as the file holds it; SampleError (counted) if unreadable."""
        try:
            return read_int(self.path)
        except (OSError, ValueError) as exc:
            self.read_errors += 1
            raise SampleError(f'counter: cannot read {self.path}: {exc}') from None

    def read_counts(self) -> int:
        """The unwrapped total; SampleError (counted) if the file is unreadable."""
        raw = self.read_raw()
        if self._last_raw is None:
            self._total = raw
        elif self.modulus:
            self._total += unwrap_delta(raw, self._last_raw, self.modulus)
        else:
            self._total += raw - self._last_raw
        self._last_raw = raw
        return self._total


# --- digital lines -------------------------------------------------------------------------
def _parse_bit(path: Path) -> bool:
    text = path.read_text().strip()
    if text not in ('0', '1'):
        raise ValueError(f'expected 0 or 1, read {text[:40]!r}')
    return text == '1'


class DigitalInput:
    """A digital input read from a file holding ``0``/``1`` (sysfs GPIO ``value``).

    ``read()`` is whether the line is active: the file reads ``1``, or ``0`` when
    ``active_low`` (a drive-ready output wired as the fault input is active low).
    """

    def __init__(self, path: str | Path, *, active_low: bool = False) -> None:
        """Check the file exists; DriveError if not."""
        self.path = Path(path)
        self.active_low = bool(active_low)
        self.read_errors = 0
        if not self.path.is_file():
            raise DriveError(f'digital input: {self.path} does not exist')

    def read(self) -> bool:
        """Whether the line is active; SampleError (counted) if unreadable or not 0/1."""
        try:
            level = _parse_bit(self.path)
        except (OSError, ValueError) as exc:
            self.read_errors += 1
            raise SampleError(f'digital input: cannot read {self.path}: {exc}') from None
        return level != self.active_low


class EnableLine:
    """A drive's enable input: a file taking ``0``/``1`` (sysfs GPIO ``value``, inverted when
    ``active_low``) or, with :meth:`on_dac`, a DAC channel driven to an on-voltage.

    ``set`` writes, then reads back and refuses a line that does not follow (DriveError).
    Construction checks the file is writable and rewrites its current level.
    """

    def __init__(self, path: str | Path, *, active_low: bool = False) -> None:
        """A GPIO-like line; DriveError if its file is missing, unreadable or not writable."""
        self.path = Path(path)
        self.active_low = bool(active_low)
        self._dac: IioDacWriter | None = None
        self._on_v = self._off_v = 0.0
        self._on_raw = 0
        self.write_errors = 0
        _check_writable(self.path, 'enable line')
        try:
            level = _parse_bit(self.path)
            write_attribute(self.path, '1' if level else '0')
        except (OSError, ValueError) as exc:
            raise DriveError(f'enable line: {self.path} cannot be read and rewritten: '
                             f'{exc}') from None

    @classmethod
    def on_dac(cls, dac: IioDacWriter, on_v: float, off_v: float = 0.0) -> EnableLine:
        """An enable driven by a DAC channel: ``on_v`` when on, ``off_v`` when off."""
        if not (math.isfinite(on_v) and math.isfinite(off_v)) or on_v == off_v:
            raise ConfigError(f'enable on {on_v} V / off {off_v} V: need two finite, '
                              f'different voltages')
        line = cls.__new__(cls)
        line.path = dac.raw_path
        line.active_low = False
        line._dac = dac
        line._on_v, line._off_v = float(on_v), float(off_v)
        line._on_raw = dac.code(line._on_v)
        line.write_errors = 0
        return line

    @property
    def source(self) -> str:
        """The file written, for diagnostics."""
        return str(self.path)

    def set(self, on: bool) -> None:
        """Drive the line and check it reads back so; DriveError (counted) otherwise."""
        if self._dac is not None:
            try:
                self._dac.write_volts(self._on_v if on else self._off_v)
            except DriveError as exc:
                self.write_errors += 1
                raise DriveError(f'enable line: {exc}') from None
        else:
            level = on != self.active_low
            try:
                write_attribute(self.path, '1' if level else '0')
            except OSError as exc:
                self.write_errors += 1
                raise DriveError(f'enable line: cannot write {self.path}: {exc}') from None
        if self.read() != on:
            self.write_errors += 1
            raise DriveError(f'enable line: {self.path} does not read back '
                             f'{"on" if on else "off"} after the write')

    def read(self) -> bool:
        """Whether the line reads on now; DriveError if it cannot be read."""
        if self._dac is not None:
            return self._dac.read_raw() == self._on_raw
        try:
            level = _parse_bit(self.path)
        except (OSError, ValueError) as exc:
            raise DriveError(f'enable line: cannot read back {self.path}: {exc}') from None
        return level != self.active_low
