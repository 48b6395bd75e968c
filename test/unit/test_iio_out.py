"""The sysfs outputs of his_control/io/iio_out.py on folders shaped like sysfs: the IIO DAC
writer's volts -> code with scale, offset and both clamps, its refusals; the counter reader's
unwrap; the enable line and the digital input."""
from __future__ import annotations

import math
import os
from pathlib import Path

import pytest

from his_control.core.errors import ConfigError, SampleError
from his_control.io.drive import DriveError
from his_control.io.iio_out import (CounterReader, DigitalInput, EnableLine, IioDacWriter,
                                    raw_range, raw_to_volts, unwrap_delta, volts_to_raw,
                                    write_attribute)


def dac_folder(tmp_path: Path, files: dict[str, str]) -> Path:
    d = tmp_path / 'iio:device1'
    d.mkdir()
    (d / 'name').write_text('ad5764\n')
    for name, text in files.items():
        (d / name).write_text(text)
    return d


def raw_of(d: Path, k: int = 0) -> int:
    return int((d / f'out_voltage{k}_raw').read_text())


# --- conversions ---------------------------------------------------------------------------
def test_raw_range_unsigned_and_signed() -> None:
    assert raw_range(16, False) == (0, 65535)
    assert raw_range(16, True) == (-32768, 32767)
    assert raw_range(12, False) == (0, 4095)
    for bad in (0, 33, True):
        with pytest.raises(ConfigError, match='bits'):
            raw_range(bad, False)


def test_volts_raw_conversions_with_scale_and_offset() -> None:
    # bipolar 16-bit unsigned DAC: 20 V over 65536 codes, offset -32768
    scale = 20000.0 / 65536.0
    assert volts_to_raw(0.0, scale, -32768) == 32768.0
    assert volts_to_raw(5.0, scale, -32768) == pytest.approx(32768 + 16384)
    assert volts_to_raw(-10.0, scale, -32768) == pytest.approx(0.0)
    assert raw_to_volts(49152, scale, -32768) == pytest.approx(5.0)
    # signed, no offset: 0.5 mV per code
    assert volts_to_raw(-1.25, 0.5) == pytest.approx(-2500.0)
    assert raw_to_volts(-2500, 0.5) == pytest.approx(-1.25)


def test_unwrap_delta_takes_the_short_way_round() -> None:
    m = 4096
    assert unwrap_delta(10, 4090, m) == 16          # wrapped upwards
    assert unwrap_delta(4090, 10, m) == -16         # wrapped downwards
    assert unwrap_delta(1000, 900, m) == 100
    assert unwrap_delta(900, 1000, m) == -100
    assert unwrap_delta(2048, 0, m) == 2048         # exactly half: taken positive
    # a signed 32-bit count wrapping from its top to its bottom
    assert unwrap_delta(-(1 << 31), (1 << 31) - 1, 1 << 32) == 1


# --- DAC writer ----------------------------------------------------------------------------
def test_dac_writes_volts_with_channel_scale_and_offset(tmp_path: Path) -> None:
    d = dac_folder(tmp_path, {'out_voltage0_raw': '32768\n',
                              'out_voltage0_scale': f'{20000.0 / 65536.0!r}\n',
                              'out_voltage0_offset': '-32768\n',
                              'out_voltage_scale': '99\n'})    # per-channel scale wins
    dac = IioDacWriter(d, 0, bits=16, signed=False)
    assert dac.offset == -32768.0
    assert dac.write_volts(2.5) == pytest.approx(2.5)
    assert raw_of(d) == 32768 + 8192
    # -3.3 V: -3.3e3 / 0.30517578125 = -10813.44 -> round -> -10813 -> + 32768
    written = dac.write_volts(-3.3)
    assert raw_of(d) == 32768 - 10813
    assert written == pytest.approx((-10813) * 20000.0 / 65536.0 / 1000.0)
    assert abs(written - (-3.3)) <= 0.5 * 20.0 / 65536.0
    assert dac.clamped == 0 and dac.write_errors == 0


def test_dac_device_wide_scale_signed_codes(tmp_path: Path) -> None:
    d = dac_folder(tmp_path, {'out_voltage2_raw': '0\n', 'out_voltage_scale': '0.5\n'})
    dac = IioDacWriter(d, 2, bits=16, signed=True)
    dac.write_volts(-1.25)
    assert raw_of(d, 2) == -2500
    dac.write_volts(0.0)
    assert (d / 'out_voltage2_raw').read_text() == '0'      # no old value's tail left


def test_dac_clamps_to_the_volt_range_and_to_the_code_range(tmp_path: Path) -> None:
    d = dac_folder(tmp_path, {'out_voltage0_raw': '2048\n', 'out_voltage0_scale': '5.0\n',
                              'out_voltage0_offset': '-2048\n'})
    # 12-bit unsigned, 5 mV per code around 2048: codes reach -10.24..+10.235 V
    dac = IioDacWriter(d, 0, bits=12, signed=False, min_v=-10.0, max_v=10.0)
    assert dac.write_volts(12.0) == pytest.approx(10.0)      # the volt range
    assert raw_of(d) == 2048 + 2000
    assert dac.write_volts(-50.0) == pytest.approx(-10.0)
    assert raw_of(d) == 48
    assert dac.clamped == 2
    # a wider volt range than the codes reach: the code range clamps
    wide = IioDacWriter(d, 0, bits=12, signed=False, min_v=-20.0, max_v=20.0)
    assert wide.write_volts(15.0) == pytest.approx((4095 - 2048) * 5.0 / 1000.0)
    assert raw_of(d) == 4095
    assert wide.write_volts(-15.0) == pytest.approx(-10.24)
    assert raw_of(d) == 0
    assert wide.clamped == 2


def test_dac_refuses_nan_and_inf(tmp_path: Path) -> None:
    d = dac_folder(tmp_path, {'out_voltage0_raw': '7\n', 'out_voltage0_scale': '1\n'})
    dac = IioDacWriter(d, 0, signed=True)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(SampleError, match='refusing'):
            dac.write_volts(bad)
    assert raw_of(d) == 7


def test_dac_refuses_missing_folder_channel_scale_with_the_reason(tmp_path: Path) -> None:
    with pytest.raises(DriveError, match='no such folder'):
        IioDacWriter(tmp_path / 'nothing', 0)
    d = dac_folder(tmp_path, {'out_voltage1_raw': '0\n', 'out_voltage3_raw': '0\n'})
    with pytest.raises(DriveError, match='no out_voltage0_raw.*out_voltage1_raw, '
                                         'out_voltage3_raw'):
        IioDacWriter(d, 0)
    with pytest.raises(DriveError, match='no out_voltage1_scale nor out_voltage_scale'):
        IioDacWriter(d, 1)
    (d / 'out_voltage1_scale').write_text('0\n')
    with pytest.raises(DriveError, match='unusable scale'):
        IioDacWriter(d, 1)
    with pytest.raises(ConfigError, match='min_v < max_v'):
        IioDacWriter(d, 1, min_v=5.0, max_v=-5.0)
    with pytest.raises(ConfigError, match='channel'):
        IioDacWriter(d, -1)


def test_dac_refuses_an_unwritable_channel_at_open(tmp_path: Path) -> None:
    d = dac_folder(tmp_path, {'out_voltage0_scale': '1\n'})
    (d / 'out_voltage0_raw').mkdir()            # read and write fail even for root
    with pytest.raises(DriveError, match='is not a file'):
        IioDacWriter(d, 0)
    os.rmdir(d / 'out_voltage0_raw')
    (d / 'out_voltage0_raw').write_text('5\n')
    (d / 'out_voltage0_raw').chmod(0o444)
    if os.access(d / 'out_voltage0_raw', os.W_OK):
        pytest.skip('running as root: chmod 444 does not stop writes (the directory case '
                    'above covers the refusal)')
    with pytest.raises(DriveError, match='not writable'):
        IioDacWriter(d, 0)


def test_dac_write_failure_is_counted_and_raised(tmp_path: Path) -> None:
    d = dac_folder(tmp_path, {'out_voltage0_raw': '0\n', 'out_voltage0_scale': '1\n'})
    dac = IioDacWriter(d, 0, signed=True)
    (d / 'out_voltage0_raw').unlink()
    with pytest.raises(DriveError, match='cannot write 1000'):
        dac.write_volts(1.0)
    assert not (d / 'out_voltage0_raw').exists()      # never created by the writer
    assert dac.write_errors == 1
    (d / 'out_voltage0_raw').write_text('0\n')
    dac.write_volts(1.0)
    assert raw_of(d) == 1000 and dac.last_raw == 1000


def test_dac_open_keeps_the_current_code_and_powerdown(tmp_path: Path) -> None:
    d = dac_folder(tmp_path, {'out_voltage0_raw': '1234\n', 'out_voltage0_scale': '1\n',
                              'out_voltage0_powerdown': '1\n'})
    dac = IioDacWriter(d, 0)
    assert raw_of(d) == 1234 and dac.last_raw == 1234
    assert dac.powered_down is True
    dac.set_powerdown(False)
    assert (d / 'out_voltage0_powerdown').read_text() == '0'
    assert dac.powered_down is False


def test_write_attribute_never_creates(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        write_attribute(tmp_path / 'absent', '1')


# --- counter -------------------------------------------------------------------------------
def counter_folder(tmp_path: Path, ceiling: int | None) -> Path:
    d = tmp_path / 'counter0' / 'count0'
    d.mkdir(parents=True)
    (d / 'count').write_text('0\n')
    if ceiling is not None:
        (d / 'ceiling').write_text(f'{ceiling}\n')
    return d


def test_counter_subsystem_unwraps_at_its_ceiling(tmp_path: Path) -> None:
    d = counter_folder(tmp_path, ceiling=999)
    reader = CounterReader(d)                       # the countY folder is accepted too
    assert reader.kind == 'counter' and reader.modulus == 1000
    # each step is taken the short way round the 1000 codes: 990 -> 5 is +15 (a wrap up),
    # 5 -> 980 is -25 (a wrap down), 980 -> 30 is +50, 30 -> 950 is -80, 950 -> 10 is +60
    totals = []
    for raw in (990, 5, 980, 30, 950, 10):
        (d / 'count').write_text(f'{raw}\n')
        totals.append(reader.read_counts())
    assert totals == [990, 1005, 980, 1030, 950, 1010]


def test_counter_without_ceiling_takes_the_count_as_it_is(tmp_path: Path) -> None:
    d = counter_folder(tmp_path, ceiling=None)
    reader = CounterReader(d / 'count')
    assert reader.modulus == 0
    for raw in (100, -50, 70000):
        (d / 'count').write_text(f'{raw}\n')
        assert reader.read_counts() == raw


def test_iio_count_with_a_configured_modulus(tmp_path: Path) -> None:
    (tmp_path / 'in_count0_raw').write_text('65530\n')
    reader = CounterReader(tmp_path / 'in_count0_raw', modulus=65536)
    assert reader.kind == 'iio'
    assert reader.read_counts() == 65530
    (tmp_path / 'in_count0_raw').write_text('4\n')
    assert reader.read_counts() == 65540


def test_counter_refusals_and_read_errors(tmp_path: Path) -> None:
    with pytest.raises(DriveError, match='does not exist'):
        CounterReader(tmp_path / 'counter0' / 'count0' / 'count')
    (tmp_path / 'position').write_text('0\n')
    with pytest.raises(DriveError, match='neither'):
        CounterReader(tmp_path / 'position')
    d = counter_folder(tmp_path, ceiling=0)
    with pytest.raises(DriveError, match='no range'):
        CounterReader(d)
    (d / 'ceiling').write_text('4095\n')
    reader = CounterReader(d)
    (d / 'count').write_text('12.5\n')
    with pytest.raises(SampleError, match='not an integer'):
        reader.read_counts()
    (d / 'count').unlink()
    with pytest.raises(SampleError):
        reader.read_counts()
    assert reader.read_errors == 2


# --- digital lines -------------------------------------------------------------------------
def test_enable_line_gpio_sets_and_reads_back(tmp_path: Path) -> None:
    value = tmp_path / 'value'
    value.write_text('0\n')
    line = EnableLine(value)
    line.set(True)
    assert value.read_text() == '1' and line.read() is True
    line.set(False)
    assert value.read_text() == '0' and line.read() is False
    inverted = EnableLine(value, active_low=True)
    inverted.set(True)
    assert value.read_text() == '0' and inverted.read() is True


def test_enable_line_refusals(tmp_path: Path) -> None:
    with pytest.raises(DriveError, match='does not exist'):
        EnableLine(tmp_path / 'value')
    (tmp_path / 'value').write_text('maybe\n')
    with pytest.raises(DriveError, match='expected 0 or 1'):
        EnableLine(tmp_path / 'value')
    (tmp_path / 'value').write_text('0\n')
    line = EnableLine(tmp_path / 'value')
    (tmp_path / 'value').unlink()
    (tmp_path / 'value').mkdir()
    with pytest.raises(DriveError, match='cannot write'):
        line.set(True)
    assert line.write_errors == 1


def test_enable_line_on_a_dac_channel(tmp_path: Path) -> None:
    d = dac_folder(tmp_path, {'out_voltage1_raw': '0\n', 'out_voltage1_scale': '1\n'})
    line = EnableLine.on_dac(IioDacWriter(d, 1, signed=True), on_v=5.0)
    line.set(True)
    assert raw_of(d, 1) == 5000 and line.read() is True
    line.set(False)
    assert raw_of(d, 1) == 0 and line.read() is False
    with pytest.raises(ConfigError):
        EnableLine.on_dac(IioDacWriter(d, 1, signed=True), on_v=0.0)


def test_digital_input_active_high_and_low(tmp_path: Path) -> None:
    value = tmp_path / 'value'
    value.write_text('1\n')
    assert DigitalInput(value).read() is True
    assert DigitalInput(value, active_low=True).read() is False
    value.write_text('x\n')
    line = DigitalInput(value)
    with pytest.raises(SampleError, match='expected 0 or 1'):
        line.read()
    assert line.read_errors == 1
    with pytest.raises(DriveError, match='does not exist'):
        DigitalInput(tmp_path / 'absent')
