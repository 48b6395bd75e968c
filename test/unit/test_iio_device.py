"""The simulated sysfs (his_control/sim/iio_device.py): its layout, quantised inputs that the
real IioReader reads, outputs written by the real IioDacWriter read back, counters with the
wrap the CounterReader unwraps, GPIO-like lines, and every injected fault and its healing."""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from his_control.core.errors import ConfigError, SampleError
from his_control.io.drive import DriveError
from his_control.io.iio import IioReader
from his_control.io.iio_out import CounterReader, EnableLine, IioDacWriter
from his_control.sim.iio_device import (BIPOLAR_DAC, DRIVE_ENABLE, DRIVE_FAULT, LVDT_LEFT,
                                        MOTOR_COUNTER, SPEED_COMMAND, Converter, SimIioDevice,
                                        chmod_blocks_access, rig_device)


def test_rig_layout(tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    d = tmp_path / 'iio:device0'
    assert (d / 'name').read_text() == 'his_sim_daq\n'
    for k in range(5):
        for part in ('raw', 'scale', 'offset'):
            assert (d / f'in_voltage{k}_{part}').is_file()
    for k in range(2):
        assert (d / f'out_voltage{k}_raw').read_text() == '32768\n'     # 0 V
    assert (tmp_path / 'counter0' / 'count0' / 'ceiling').read_text() == f'{(1 << 32) - 1}\n'
    assert dev.counter_file(MOTOR_COUNTER) == tmp_path / 'counter0' / 'count0' / 'count'
    assert dev.gpio_file(DRIVE_ENABLE) == tmp_path / 'gpio' / DRIVE_ENABLE / 'value'
    assert (tmp_path / 'gpio' / DRIVE_FAULT / 'direction').read_text() == 'in\n'
    assert not list(tmp_path.rglob('*.tmp'))            # no temp file left behind


def test_inputs_are_quantised_and_read_by_iio_reader(tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    reader = IioReader(dev.dir, LVDT_LEFT)
    # 0.3125 mV per code: 1.23456 V -> 3950.59 -> code 3951 -> 1.2346875 V
    assert dev.set_input_volts(LVDT_LEFT, 1.23456) == pytest.approx(1.2346875)
    assert dev.input_file(LVDT_LEFT).read_text() == '3951\n'
    assert reader.read_volts() == pytest.approx(1.2346875, abs=1e-12)
    dev.set_input_volts(LVDT_LEFT, -7.5)
    assert reader.read_volts() == pytest.approx(-7.5, abs=0.3125e-3 / 2)
    # saturation at the ends of a signed 16-bit code
    assert dev.set_input_volts(LVDT_LEFT, 50.0) == pytest.approx(32767 * 0.3125e-3)
    assert reader.read_volts() == pytest.approx(32767 * 0.3125e-3)
    assert dev.set_input_volts(LVDT_LEFT, -math.inf) == pytest.approx(-32768 * 0.3125e-3)
    with pytest.raises(SampleError):
        dev.set_input_volts(LVDT_LEFT, math.nan)


def test_input_with_an_offset_is_read_back(tmp_path: Path) -> None:
    dev = SimIioDevice(tmp_path)
    conv = Converter(bits=12, signed=False, scale_mv=2.5, offset=-2048)
    dev.add_input(3, conv, volts=0.0)
    assert dev.input_file(3).read_text() == '2048\n'
    reader = IioReader(dev.dir, 3)
    assert reader.offset == -2048.0 and reader.scale_mv == 2.5
    for volts in (-5.12, -1.0, 0.0, 3.3, 5.1175):
        quantised = dev.set_input_volts(3, volts)
        assert reader.read_volts() == pytest.approx(quantised, abs=1e-12)
        assert reader.read_volts() == pytest.approx(volts, abs=1.25e-3)    # half a code


def test_outputs_written_by_the_dac_writer_read_back(tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    dac = IioDacWriter(dev.dir, SPEED_COMMAND, bits=16, signed=False)
    assert dac.offset == -32768.0
    for volts in (0.0, 3.0, -9.99, -10.0):
        written = dac.write_volts(volts)
        assert dev.output_volts(SPEED_COMMAND) == pytest.approx(written, abs=1e-12)
        assert abs(written - volts) <= 10.0 / 65536 + 1e-12      # half a code
    # +10 V is one code beyond the top (32767 * 20 V / 65536): clamped to code 65535
    assert dac.write_volts(10.0) == pytest.approx(32767 * 20.0 / 65536)
    assert dev.read_output(SPEED_COMMAND).raw == BIPOLAR_DAC.code(10.0) == 65535
    assert dac.clamped == 1


def test_output_read_never_raises(tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    out = dev.output_file(SPEED_COMMAND)
    out.write_text('')                           # a reader caught the write's truncation
    reading = dev.read_output(SPEED_COMMAND)
    assert reading.volts is None and 'not a code' in reading.problem
    out.write_text('99999\n')
    assert dev.output_volts(SPEED_COMMAND) is None and 'outside 0..65535' in dev.last_problem
    out.unlink()
    assert dev.output_volts(SPEED_COMMAND) is None and 'No such file' in dev.last_problem
    out.write_text('32768\n')
    assert dev.output_volts(SPEED_COMMAND) == 0.0 and dev.last_problem == ''


def test_counter_wraps_at_its_ceiling_and_the_reader_unwraps(tmp_path: Path) -> None:
    dev = SimIioDevice(tmp_path)
    path = dev.add_counter(0, ceiling=4095)
    reader = CounterReader(path)
    assert reader.modulus == 4096
    # steps of less than half the 4096 codes between reads, across the wrap both ways
    for total in (0, 1000, 3000, 4095, 4200, 6000, 8000, 7000, 5000, 3500, 1500, -100,
                  -2000):
        raw = dev.set_count(0, total)
        assert 0 <= raw <= 4095
        assert reader.read_counts() == total
    iio = dev.add_counter(1, style='iio', ceiling=255)
    assert iio == dev.dir / 'in_count1_raw' and not (dev.dir / 'ceiling').exists()
    reader8 = CounterReader(iio, modulus=256)
    for total in (0, 100, 200, 300, 400, 350, 250, 130, 20, -90):     # steps < 128
        dev.set_count(1, total)
        assert reader8.read_counts() == total
    with pytest.raises(ConfigError):
        dev.add_counter(2, style='encoder')


def test_gpio_lines(tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    assert dev.gpio(DRIVE_ENABLE) is False
    line = EnableLine(dev.gpio_file(DRIVE_ENABLE))
    line.set(True)
    assert dev.gpio(DRIVE_ENABLE) is True
    dev.set_gpio(DRIVE_FAULT, True)
    assert dev.gpio_file(DRIVE_FAULT).read_text() == '1\n'
    dev.gpio_file(DRIVE_ENABLE).write_text('on\n')
    assert dev.gpio(DRIVE_ENABLE) is None and 'not 0 or 1' in dev.last_problem


def test_fault_missing_and_heal_with_the_values_put_meanwhile(tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    reader = IioReader(dev.dir, LVDT_LEFT)
    f = dev.input_file(LVDT_LEFT)
    dev.set_input_volts(LVDT_LEFT, 1.0)
    dev.inject(f, 'missing')
    assert not f.exists()
    with pytest.raises(SampleError):
        reader.read_volts()
    dev.set_input_volts(LVDT_LEFT, 2.0)              # kept, not written while missing
    assert not f.exists()
    dev.heal(f)
    assert reader.read_volts() == pytest.approx(2.0, abs=0.2e-3)
    dev.heal(f)                                      # healing twice is harmless


def test_fault_garbage_and_directory(tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    reader = IioReader(dev.dir, LVDT_LEFT)
    f = dev.input_file(LVDT_LEFT)
    dev.set_input_volts(LVDT_LEFT, -1.0)
    dev.inject(f, 'garbage')
    with pytest.raises(SampleError, match='not a number'):
        reader.read_volts()
    dev.heal(f)
    assert reader.read_volts() == pytest.approx(-1.0, abs=0.2e-3)
    dev.inject(f, 'directory')
    with pytest.raises(SampleError):
        reader.read_volts()
    dev.heal(f)
    assert reader.read_volts() == pytest.approx(-1.0, abs=0.2e-3)
    # an output made a directory: the DAC writer fails, the simulator reads None
    out = dev.output_file(SPEED_COMMAND)
    dac = IioDacWriter(dev.dir, SPEED_COMMAND)
    dac.write_volts(1.0)
    dev.inject(out, 'directory')
    with pytest.raises(DriveError, match='cannot write'):
        dac.write_volts(2.0)
    assert dev.output_volts(SPEED_COMMAND) is None
    dev.heal(out)
    assert dev.output_volts(SPEED_COMMAND) == pytest.approx(1.0, abs=1e-3)   # before fault


def test_healing_garbage_keeps_what_a_driver_wrote_since(tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    dac = IioDacWriter(dev.dir, SPEED_COMMAND)
    dev.inject(dev.output_file(SPEED_COMMAND), 'garbage')
    assert dev.output_volts(SPEED_COMMAND) is None
    dac.write_volts(4.0)
    dev.heal(dev.output_file(SPEED_COMMAND))
    assert dev.output_volts(SPEED_COMMAND) == pytest.approx(4.0, abs=1e-3)


def test_fault_unreadable_and_unwritable_by_chmod(tmp_path: Path) -> None:
    if not chmod_blocks_access(tmp_path):
        pytest.skip('chmod does not stop this process (root or CAP_DAC_OVERRIDE): the '
                    "'directory' fault stands in for it in the other tests")
    dev = rig_device(tmp_path)
    reader = IioReader(dev.dir, LVDT_LEFT)
    f = dev.input_file(LVDT_LEFT)
    dev.inject(f, 'unreadable')
    with pytest.raises(SampleError, match='Permission'):
        reader.read_volts()
    dev.heal(f)
    reader.read_volts()
    out = dev.output_file(SPEED_COMMAND)
    dac = IioDacWriter(dev.dir, SPEED_COMMAND)
    dev.inject(out, 'unwritable')
    with pytest.raises(DriveError, match='Permission'):
        dac.write_volts(1.0)
    dev.heal(out)
    dac.write_volts(1.0)


def test_chmod_probe_and_fault_names(tmp_path: Path) -> None:
    assert isinstance(chmod_blocks_access(tmp_path), bool)
    assert not list(tmp_path.iterdir())            # the probe cleans up
    dev = rig_device(tmp_path)
    with pytest.raises(ConfigError, match='one of'):
        dev.inject(dev.input_file(0), 'melted')
