"""Serial DAQ reader: text lines of voltages, parsed and stamped at receipt.

:class:`SerialLineParser` is pure (bytes in, readings out); :class:`SerialPortReader` is a
thin non-blocking layer over pyserial that stamps what arrived with :func:`spread_stamps`.
:func:`parse_number` is the decimal number format of both this and the IIO reader.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

from his_control.core.errors import ConfigError
from his_control.core.lvdt.params import LINE_FORMATS
from his_control.core.units import NS


_NUMBER = re.compile(r'[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)',
                     re.IGNORECASE)


def parse_number(text: str) -> float:
    """A decimal number (``nan`` and ``inf`` allowed); ValueError for anything else."""
    if not _NUMBER.fullmatch(text):
        raise ValueError(f'not a number: {text[:40]!r}')
    return float(text)


@dataclass(frozen=True)
class SerialLine:
    """One parsed DAQ line: the voltage (V) and, in time_volts format, the DAQ's time (s)."""

    volts: float
    device_time_s: float | None = None


class SerialLineParser:
    """Splits a serial byte stream into readings; bad lines are counted, never raised.

    Formats (ASCII, one reading per line, ``\\n`` or ``\\r\\n`` terminated):

    ``volts``
        ``<volts>``, e.g. ``-3.2105``
    ``time_volts``
        ``<device time in s>,<volts>``, e.g. ``12.345,-3.2105`` (spaces around the comma
        allowed); the device time is passed on, not used as the stamp.

    Numbers are decimal (exponent allowed); ``nan`` and ``inf`` are passed on for the checker
    to classify. Blank lines are skipped. Anything else, and a line longer than
    ``max_line_bytes``, is garbage: counted in ``garbage`` and dropped. Until ``synced``, bytes
    up to the first line end are dropped: a port opened mid-line starts with a fragment.
    """

    def __init__(self, line_format: str = 'volts', *, synced: bool = False,
                 max_line_bytes: int = 128) -> None:
        """Parse ``line_format`` lines; ``synced`` if the stream starts at a line boundary."""
        if line_format not in LINE_FORMATS:
            raise ConfigError(f'line_format={line_format!r}: must be one of '
                              f'{", ".join(LINE_FORMATS)}')
        self.line_format = line_format
        self.max_line_bytes = max_line_bytes
        self.synced = synced
        self.lines = 0
        self.garbage = 0
        self._buf = bytearray()
        self._overlong = False

    def resync(self) -> None:
        """Forget the partial line; drop bytes up to the next line end (a reopened port)."""
        self._buf.clear()
        self._overlong = False
        self.synced = False

    def feed(self, data: bytes) -> list[SerialLine]:
        """Take bytes as they came; the complete lines' readings, in order."""
        out: list[SerialLine] = []
        self._buf.extend(data)
        while True:
            end = self._buf.find(b'\n')
            if end < 0:
                break
            line = bytes(self._buf[:end])
            del self._buf[:end + 1]
            if not self.synced:
                self.synced = True
                continue
            if self._overlong:
                self._overlong = False  # its end: already counted
                continue
            parsed = self._parse(line)
            if parsed is not None:
                out.append(parsed)
        if len(self._buf) > self.max_line_bytes:
            # No line end in sight: a wrong baud rate or a binary stream. Drop to the next one.
            self._buf.clear()
            if self.synced and not self._overlong:
                self.garbage += 1
            self._overlong = True
        return out

    def _parse(self, line: bytes) -> SerialLine | None:
        text = line.strip(b' \t\r')
        if not text:
            return None
        if len(text) > self.max_line_bytes:
            self.garbage += 1
            return None
        try:
            fields = [f.strip() for f in text.decode('ascii').split(',')]
            if self.line_format == 'volts':
                if len(fields) != 1:
                    raise ValueError('one field expected')
                reading = SerialLine(parse_number(fields[0]))
            else:
                if len(fields) != 2:
                    raise ValueError('two fields expected')
                t = parse_number(fields[0])
                if not math.isfinite(t):
                    raise ValueError('non-finite device time')
                reading = SerialLine(parse_number(fields[1]), t)
        except (UnicodeDecodeError, ValueError):
            self.garbage += 1
            return None
        self.lines += 1
        return reading


def spread_stamps(rx_ns: int, count: int, period_ns: int, after_ns: int | None) -> list[int]:
    """Stamps for ``count`` readings that arrived together at ``rx_ns``.

    A serial read returns what queued since the last one; the readings were sampled about a
    period apart, the last at about ``rx_ns``. Stamps go back from ``rx_ns`` one period each,
    strictly increasing and later than ``after_ns`` (the previous batch's last stamp).
    A clock that went back (``rx_ns <= after_ns``) gets ``rx_ns`` for all: the checker sees it.
    """
    if count <= 0:
        return []
    if after_ns is not None and rx_ns <= after_ns:
        return [rx_ns] * count
    out: list[int] = []
    last = after_ns if after_ns is not None else rx_ns - count * period_ns - 1
    for i in range(count):
        t = max(rx_ns - (count - 1 - i) * period_ns, last + 1)
        out.append(t)
        last = t
    return out


class SerialPortReader:
    """Reads DAQ lines from a serial port without blocking; reopens a lost port.

    A thin layer over pyserial (``timeout=0``): :meth:`read` returns the readings that
    arrived since the last call, stamped with :func:`spread_stamps` from the receipt time.
    """

    def __init__(self, port: str, baud_rate: int, line_format: str, sample_period_ns: int,
                 retry_s: float = 1.0) -> None:
        """Open ``port``; ConfigError if it cannot be opened (a wrong path at start)."""
        self.port = port
        self.baud_rate = baud_rate
        self.parser = SerialLineParser(line_format)
        self.sample_period_ns = int(sample_period_ns)
        self.retry_ns = int(retry_s * NS)
        self.port_errors = 0
        self.last_error = ''
        self._serial: Any = None
        self._last_stamp: int | None = None
        self._last_attempt_ns: int | None = None
        try:
            self._open()
        except OSError as exc:
            raise ConfigError(f'serial.port={port!r}: cannot open: {exc}') from None

    @property
    def is_open(self) -> bool:
        """True while the port is open."""
        return self._serial is not None

    def _open(self) -> None:
        import serial  # pyserial: imported here so the rest of the module needs none
        self._serial = serial.Serial(self.port, self.baud_rate, timeout=0)
        self._serial.reset_input_buffer()
        self.parser.resync()

    def read(self, now_ns: int) -> list[tuple[int, SerialLine]]:
        """Readings received by ``now_ns`` with their stamps; [] when none or the port is lost."""
        if self._serial is None:
            if self._last_attempt_ns is not None and now_ns - self._last_attempt_ns < \
                    self.retry_ns:
                return []
            self._last_attempt_ns = now_ns
            try:
                self._open()
            except OSError as exc:  # serial.SerialException is an OSError
                self.last_error = f'cannot reopen {self.port}: {exc}'
                return []
        try:
            data = self._serial.read(4096)
        except OSError as exc:
            self.port_errors += 1
            self.last_error = f'{self.port} lost: {exc}'
            self._last_attempt_ns = now_ns
            self.close()
            return []
        lines = self.parser.feed(data) if data else []
        stamps = spread_stamps(now_ns, len(lines), self.sample_period_ns, self._last_stamp)
        if stamps:
            self._last_stamp = stamps[-1]
        return list(zip(stamps, lines))

    def close(self) -> None:
        """Close the port (safe to call twice)."""
        if self._serial is not None:
            try:
                self._serial.close()
            except OSError:
                pass
            self._serial = None
