"""The device readers of the hardware I/O layer (his_control/io): the IIO (sysfs) ADC on
folders shaped like sysfs, the serial DAQ's line parser and its port reader on a
pseudo-terminal."""
from __future__ import annotations

import math
import os
import time
from pathlib import Path

import pytest

from his_control.core.errors import ConfigError, SampleError
from his_control.core.units import NS
from his_control.io.iio import IioReader
from his_control.io.serial_daq import SerialLine, SerialLineParser, SerialPortReader, spread_stamps

PERIOD_NS = NS // 200          # 200 Hz
T0_NS = 1_000 * NS             # an arbitrary start: nothing may depend on t = 0


# --- IIO reader ----------------------------------------------------------------------------
def fake_iio(tmp_path: Path, files: dict[str, str]) -> Path:
    """A sysfs-like device folder with the given attribute files."""
    d = tmp_path / 'iio:device0'
    d.mkdir()
    (d / 'name').write_text('ads1115\n')
    for name, text in files.items():
        (d / name).write_text(text)
    return d


def test_iio_reader_per_channel_scale_and_offset(tmp_path: Path) -> None:
    d = fake_iio(tmp_path, {'in_voltage0_raw': '1000\n', 'in_voltage0_scale': '0.5\n',
                            'in_voltage0_offset': '-10\n', 'in_voltage_scale': '99\n'})
    reader = IioReader(d, 0)
    assert reader.read_volts() == pytest.approx((1000 - 10) * 0.5 / 1000.0, rel=1e-12)
    (d / 'in_voltage0_raw').write_text('-2000\n')      # signed converters go negative
    assert reader.read_volts() == pytest.approx((-2000 - 10) * 0.5 / 1000.0, rel=1e-12)


def test_iio_reader_device_wide_scale(tmp_path: Path) -> None:
    d = fake_iio(tmp_path, {'in_voltage2_raw': '21845\n', 'in_voltage_scale': '0.1875\n',
                            'in_voltage0_raw': '1\n'})
    reader = IioReader(d, 2)
    assert reader.offset == 0.0
    assert reader.read_volts() == pytest.approx(21845 * 0.1875e-3, rel=1e-12)


def test_iio_reader_processed_input(tmp_path: Path) -> None:
    d = fake_iio(tmp_path, {'in_voltage1_input': '-4250\n'})
    assert IioReader(d, 1).read_volts() == pytest.approx(-4.25, rel=1e-12)


def test_iio_reader_refuses_a_missing_device_channel_or_scale(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match='no such folder'):
        IioReader(tmp_path / 'nothing', 0)
    d = fake_iio(tmp_path, {'in_voltage0_raw': '5\n', 'in_voltage3_raw': '5\n'})
    with pytest.raises(ConfigError, match='in_voltage0_raw, in_voltage3_raw'):
        IioReader(d, 1)
    with pytest.raises(ConfigError, match='scale'):
        IioReader(d, 0)


def test_iio_reader_counts_unreadable_values(tmp_path: Path) -> None:
    d = fake_iio(tmp_path, {'in_voltage0_raw': '12\n', 'in_voltage0_scale': '1.0\n'})
    reader = IioReader(d, 0)
    for text in ('', 'abc\n', '1 2\n'):
        (d / 'in_voltage0_raw').write_text(text)
        with pytest.raises(SampleError):
            reader.read_volts()
    (d / 'in_voltage0_raw').unlink()
    with pytest.raises(SampleError):
        reader.read_volts()
    assert reader.read_errors == 4
    (d / 'in_voltage0_raw').write_text('7\n')
    assert reader.read_volts() == pytest.approx(0.007)


# --- serial --------------------------------------------------------------------------------
def test_serial_parser_partial_lines_and_line_ends() -> None:
    parser = SerialLineParser('volts', synced=True)
    stream = b'1.25\n-3.5\r\n+0.125\n  2e-3 \n7.'
    out: list[SerialLine] = []
    for i in range(len(stream)):             # byte by byte: every split point
        out += parser.feed(stream[i:i + 1])
    assert [r.volts for r in out] == [1.25, -3.5, 0.125, 0.002]
    assert parser.feed(b'5\n')[0].volts == 7.5
    assert parser.garbage == 0 and parser.lines == 5


def test_serial_parser_counts_and_drops_garbage() -> None:
    parser = SerialLineParser('volts', synced=True)
    out = parser.feed(b'1.0\nhello\n1.0,2.0\n1.2.3\n\xff\xfe\n0x10\n1_000\n\n\n2.0\n')
    assert [r.volts for r in out] == [1.0, 2.0]
    assert parser.garbage == 6
    # NaN and inf are readings (the DAQ says its input is bad): the checker classifies them.
    special = parser.feed(b'nan\n-inf\n')
    assert math.isnan(special[0].volts) and special[1].volts == float('-inf')


def test_serial_parser_drops_overlong_lines() -> None:
    parser = SerialLineParser('volts', synced=True, max_line_bytes=16)
    assert parser.feed(b'1' * 40) == []            # no line end: a binary stream
    assert parser.feed(b'2' * 40) == []
    assert [r.volts for r in parser.feed(b'333\n4.5\n')] == [4.5]
    assert parser.garbage == 1
    assert parser.feed(b'9' * 30 + b'\n') == []    # complete but too long
    assert parser.garbage == 2


def test_serial_parser_drops_the_first_fragment_until_synced() -> None:
    parser = SerialLineParser('volts')
    assert parser.feed(b'59\n1.5\n') == [SerialLine(1.5)]
    assert parser.garbage == 0
    parser.resync()
    assert parser.feed(b'.25\n2.5\n') == [SerialLine(2.5)]


def test_serial_parser_time_volts_format() -> None:
    parser = SerialLineParser('time_volts', synced=True)
    out = parser.feed(b'12.345,-3.2105\n12.350 , 1.0\n1.0\nnan,1.0\n1,2,3\n')
    assert out == [SerialLine(-3.2105, 12.345), SerialLine(1.0, 12.35)]
    assert parser.garbage == 3
    with pytest.raises(ConfigError):
        SerialLineParser('binary')


def test_spread_stamps() -> None:
    p = PERIOD_NS
    assert spread_stamps(T0_NS, 0, p, None) == []
    assert spread_stamps(T0_NS, 1, p, None) == [T0_NS]
    assert spread_stamps(T0_NS, 3, p, None) == [T0_NS - 2 * p, T0_NS - p, T0_NS]
    # Never before the previous batch's last stamp, always increasing.
    assert spread_stamps(T0_NS, 3, p, T0_NS - p - 10) == [T0_NS - p - 9, T0_NS - p, T0_NS]
    assert spread_stamps(T0_NS, 3, p, T0_NS - 2) == [T0_NS - 1, T0_NS, T0_NS + 1]
    assert spread_stamps(T0_NS, 2, p, T0_NS + 5) == [T0_NS, T0_NS]


def _read_until(reader: SerialPortReader, count: int,
                timeout_s: float = 2.0) -> list[tuple[int, SerialLine]]:
    got: list[tuple[int, SerialLine]] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < count and time.monotonic() < deadline:
        got += reader.read(time.monotonic_ns())
        time.sleep(0.005)
    return got


def test_serial_port_reader_on_a_pseudo_terminal() -> None:
    master, slave = os.openpty()
    try:
        reader = SerialPortReader(os.ttyname(slave), 115200, 'volts', PERIOD_NS)
        try:
            os.write(master, b'7.5\n')        # may be a fragment to the reader: dropped
            os.write(master, b'0.5\n-1.25\nxx\n2.')
            got = _read_until(reader, 2)
            assert [line.volts for _, line in got] == [0.5, -1.25]
            os.write(master, b'75\n')
            got += _read_until(reader, 1)
            assert [line.volts for _, line in got] == [0.5, -1.25, 2.75]
            stamps = [t for t, _ in got]
            assert stamps == sorted(stamps) and len(set(stamps)) == 3
            assert reader.parser.garbage == 1 and reader.port_errors == 0
        finally:
            reader.close()
    finally:
        os.close(master)
        os.close(slave)


def test_serial_port_reader_survives_losing_the_port() -> None:
    master, slave = os.openpty()
    reader = SerialPortReader(os.ttyname(slave), 115200, 'volts', PERIOD_NS)
    try:
        os.close(master)    # the DAQ unplugged: reads fail with EIO
        os.close(slave)
        deadline = time.monotonic() + 2.0
        while reader.is_open and time.monotonic() < deadline:
            assert reader.read(time.monotonic_ns()) == []
            time.sleep(0.005)
        assert not reader.is_open and reader.port_errors == 1
        assert reader.read(time.monotonic_ns() + 2 * NS) == []   # a retry that fails
        assert reader.last_error
    finally:
        reader.close()


def test_serial_port_reader_refuses_a_missing_port(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match='serial.port'):
        SerialPortReader(str(tmp_path / 'ttyUSB9'), 115200, 'volts', PERIOD_NS)
