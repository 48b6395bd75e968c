"""The analog motor drive (his_control/io/analog_drive.py) end to end against the simulated
sysfs (his_control/sim/iio_device.py): its configuration's refusals, open's refusals with the
reason, the command's volts and codes, speed and position feedback from the encoder and from
the LVDT through the lead, stop, fault latch and reset, and the poll's problems. Time is
passed as now_ns; nothing sleeps."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from his_control.core.errors import ConfigError
from his_control.core.units import NS
from his_control.io.analog_drive import AnalogDrive, AnalogDriveConfig, lvdt_to_motor_rad
from his_control.io.drive import DriveError, MotorDrive
from his_control.sim.iio_device import (BIPOLAR_DAC, DRIVE_ENABLE, DRIVE_FAULT, LVDT_LEFT,
                                        MOTOR_COUNTER, ROLL_ACTUATOR, SPEED_COMMAND,
                                        SimIioDevice, rig_device)

T0 = 5_000 * NS                      # an arbitrary start: nothing may depend on t = 0
MS = NS // 1000
ZERO_CODE = 32768                    # 0 V on the bipolar DAC
LSB_V = 20.0 / 65536                 # its volts per code
#: rpm_per_volt=300: 10 V is 3000 rpm; volts per rad/s = 1 / (300 * 2 pi / 60)
GAIN_V_PER_RAD_S = 1.0 / (300.0 * 2.0 * math.pi / 60.0)


def config(dev: SimIioDevice, **kw: Any) -> AnalogDriveConfig:
    values: dict[str, Any] = dict(
        dac_device_dir=str(dev.dir), dac_channel=SPEED_COMMAND, dac_bits=16,
        dac_signed=False, rpm_per_volt=300.0, feedback='counter',
        counter_path=str(dev.counter_file(MOTOR_COUNTER)), counts_per_rev=4096.0,
        enable_path=str(dev.gpio_file(DRIVE_ENABLE)), fault_path=str(dev.gpio_file(DRIVE_FAULT)),
        feedback_timeout_s=0.05)
    values.update(kw)
    return AnalogDriveConfig(**values)


def opened(tmp_path: Path, **kw: Any) -> tuple[SimIioDevice, AnalogDrive]:
    dev = rig_device(tmp_path)
    drive = AnalogDrive(config(dev, **kw))
    drive.open(T0)
    return dev, drive


def code(dev: SimIioDevice, k: int = SPEED_COMMAND) -> int | None:
    return dev.read_output(k).raw


# --- configuration -------------------------------------------------------------------------
def test_gain_from_rpm_per_volt_or_volts_per_rad_s(tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    assert config(dev).gain_v_per_rad_s == pytest.approx(0.0318309886, rel=1e-9)
    assert config(dev, rpm_per_volt=0.0, volts_per_rad_s=0.02).gain_v_per_rad_s == 0.02
    assert config(dev, rpm_per_volt=-300.0).gain_v_per_rad_s == pytest.approx(-0.0318309886)


@pytest.mark.parametrize('kw, reason', [
    (dict(dac_device_dir=''), 'dac_device_dir is empty'),
    (dict(volts_per_rad_s=0.02), 'exactly one drive gain'),
    (dict(rpm_per_volt=0.0), 'exactly one drive gain'),
    (dict(zero_trim_v=0.5, command_limit_v=0.4), 'zero_trim_v=0.5'),
    (dict(command_limit_v=12.0), 'must be at most 10.0'),
    (dict(counter_path=''), 'feedback=counter needs counter_path'),
    (dict(counts_per_rev=0.0), 'counts_per_rev=0.0'),
    (dict(feedback='lvdt'), 'feedback=lvdt needs lvdt_device_dir'),
    (dict(feedback='lvdt', lvdt_device_dir='/x', lvdt_m_per_v=0.0), 'lvdt_m_per_v=0.0'),
    (dict(feedback='tacho'), 'must be one of counter, lvdt'),
    (dict(enable_path=''), 'enable=gpio needs enable_path'),
    (dict(enable='dac', enable_dac_channel=SPEED_COMMAND), "the command's own channel"),
    (dict(enable='dac', enable_dac_channel=1, enable_on_v=0.5), 'too close to off'),
    (dict(dac_bits=40), 'must be at most 32'),
    (dict(lead_m_per_rev=0.0), 'must be greater than 0.0'),
])
def test_config_refuses_with_the_reason(tmp_path: Path, kw: dict[str, Any],
                                        reason: str) -> None:
    dev = rig_device(tmp_path)
    with pytest.raises(ConfigError, match=reason):
        config(dev, **kw)


def test_lvdt_to_motor_angle_through_the_lead() -> None:
    assert lvdt_to_motor_rad(0.0025, 0.005) == pytest.approx(math.pi)          # half a lead
    assert lvdt_to_motor_rad(-0.04, 0.005) == pytest.approx(-16.0 * math.pi)   # the end stop
    assert lvdt_to_motor_rad(0.0123, 0.005) == pytest.approx(15.4566358618, rel=1e-9)


# --- open ----------------------------------------------------------------------------------
def test_is_a_motor_drive_and_needs_open(tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    drive: MotorDrive = AnalogDrive(config(dev))
    for call in (lambda: drive.enable(T0, 1.0), lambda: drive.set_velocity(0.0, T0),
                 lambda: drive.poll(T0), lambda: drive.quick_stop(T0)):
        with pytest.raises(DriveError, match='not open'):
            call()
    drive.close()                                   # closing an unopened drive is harmless


def test_open_refuses_a_missing_or_unwritable_dac_with_the_reason(tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    with pytest.raises(DriveError, match='no such folder'):
        AnalogDrive(config(dev, dac_device_dir=str(tmp_path / 'iio:device9'))).open(T0)
    with pytest.raises(DriveError, match='no out_voltage5_raw.*out_voltage0_raw'):
        AnalogDrive(config(dev, dac_channel=5)).open(T0)
    dev.inject(dev.output_file(SPEED_COMMAND), 'directory')       # not writable, even as root
    with pytest.raises(DriveError, match='out_voltage0_raw is not a file'):
        AnalogDrive(config(dev)).open(T0)
    dev.heal(dev.output_file(SPEED_COMMAND))
    dev.inject(dev.gpio_file(DRIVE_ENABLE), 'missing')
    with pytest.raises(DriveError, match='enable line.*does not exist'):
        AnalogDrive(config(dev)).open(T0)
    dev.heal(dev.gpio_file(DRIVE_ENABLE))
    with pytest.raises(DriveError, match='counter.*does not exist'):
        AnalogDrive(config(dev, counter_path=str(tmp_path / 'counter0/count7/count'))).open(T0)
    with pytest.raises(DriveError, match='lvdt feedback.*no in_voltage9_raw'):
        AnalogDrive(config(dev, feedback='lvdt', lvdt_device_dir=str(dev.dir),
                           lvdt_channel=9)).open(T0)
    dev.inject(dev.counter_file(MOTOR_COUNTER), 'garbage')
    with pytest.raises(DriveError, match='first reading failed'):
        AnalogDrive(config(dev)).open(T0)


def test_open_commands_zero_with_the_enable_low(tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    dev.output_file(SPEED_COMMAND).write_text('50000\n')    # left over from an earlier run
    dev.set_gpio(DRIVE_ENABLE, True)
    dev.add_output(SPEED_COMMAND, powerdown=True)
    drive = AnalogDrive(config(dev))
    identity = drive.open(T0)
    assert code(dev) == ZERO_CODE and dev.gpio(DRIVE_ENABLE) is False
    assert (dev.dir / 'out_voltage0_powerdown').read_text() == '0'      # powered up
    assert drive.state == 'disabled'
    assert identity.values['dac'] == str(dev.output_file(SPEED_COMMAND))
    assert identity.values['feedback'] == str(dev.counter_file(MOTOR_COUNTER))
    assert identity.values['enable'] == str(dev.gpio_file(DRIVE_ENABLE))
    fb = drive.poll(T0 + MS)
    assert fb.problems == () and fb.state == 'disabled' and not fb.enabled


# --- command -------------------------------------------------------------------------------
def test_enable_raises_the_line_and_set_velocity_writes_the_code(tmp_path: Path) -> None:
    dev, drive = opened(tmp_path)
    with pytest.raises(DriveError, match="is 'disabled'"):
        drive.set_velocity(10.0, T0)
    drive.set_velocity(0.0, T0)                    # zero is always accepted
    drive.enable(T0, 0.5)
    assert dev.gpio(DRIVE_ENABLE) is True and drive.state == 'enabled'
    assert drive.poll(T0 + MS).enabled
    # 100 rad/s * 0.0318310 V/(rad/s) = 3.18310 V = 10430.38 codes above 0 V
    drive.set_velocity(100.0, T0 + MS)
    assert code(dev) == ZERO_CODE + 10430
    assert drive.last_command_v == pytest.approx(100.0 * GAIN_V_PER_RAD_S, abs=LSB_V / 2)
    assert dev.output_volts(SPEED_COMMAND) == pytest.approx(drive.last_command_v)
    drive.set_velocity(-25.0, T0 + 2 * MS)         # -0.795775 V = -2607.59 -> -2608 codes
    assert code(dev) == ZERO_CODE - 2608
    # beyond the limit: +-10 V (the top code is one short of +10 V on this DAC)
    drive.set_velocity(1000.0, T0 + 3 * MS)
    assert code(dev) == 65535
    drive.set_velocity(-1000.0, T0 + 4 * MS)
    assert code(dev) == 0 and drive.last_command_v == pytest.approx(-10.0)
    assert drive.clamped == 2
    with pytest.raises(DriveError, match='refusing'):
        drive.set_velocity(math.nan, T0)


def test_command_limit_and_zero_trim(tmp_path: Path) -> None:
    dev, drive = opened(tmp_path, command_limit_v=5.0, zero_trim_v=0.05)
    assert code(dev) == BIPOLAR_DAC.code(0.05)                # zero speed is the trim
    drive.enable(T0, 0.5)
    drive.set_velocity(1000.0, T0)
    assert drive.last_command_v == pytest.approx(5.0, abs=LSB_V / 2)
    drive.set_velocity(10.0, T0)                               # 0.318 V + 0.05 V
    assert drive.last_command_v == pytest.approx(10.0 * GAIN_V_PER_RAD_S + 0.05,
                                                 abs=LSB_V / 2)
    drive.quick_stop(T0)
    assert dev.output_volts(SPEED_COMMAND) == pytest.approx(0.05, abs=LSB_V / 2)


def test_quick_stop_and_disable_zero_and_line_low(tmp_path: Path) -> None:
    dev, drive = opened(tmp_path)
    drive.enable(T0, 0.5)
    drive.set_velocity(200.0, T0)
    drive.quick_stop(T0 + MS)
    assert code(dev) == ZERO_CODE and dev.output_volts(SPEED_COMMAND) == 0.0
    assert dev.gpio(DRIVE_ENABLE) is False and drive.state == 'disabled'
    drive.enable(T0 + 2 * MS, 0.5)
    drive.set_velocity(-50.0, T0 + 2 * MS)
    drive.disable(T0 + 3 * MS)
    assert code(dev) == ZERO_CODE and dev.gpio(DRIVE_ENABLE) is False
    assert drive.poll(T0 + 4 * MS).state == 'disabled'


def test_close_stops_and_is_safe_twice(tmp_path: Path) -> None:
    dev, drive = opened(tmp_path)
    drive.enable(T0, 0.5)
    drive.set_velocity(80.0, T0)
    drive.close()
    assert code(dev) == ZERO_CODE and dev.gpio(DRIVE_ENABLE) is False
    drive.close()
    with pytest.raises(DriveError, match='not open'):
        drive.set_velocity(0.0, T0)


def test_enable_on_a_dac_channel(tmp_path: Path) -> None:
    dev, drive = opened(tmp_path, enable='dac', enable_dac_channel=ROLL_ACTUATOR,
                        enable_on_v=5.0, enable_path='')
    assert code(dev, ROLL_ACTUATOR) == ZERO_CODE
    drive.enable(T0, 0.5)
    assert dev.output_volts(ROLL_ACTUATOR) == pytest.approx(5.0, abs=LSB_V / 2)
    assert drive.poll(T0 + MS).problems == ()
    drive.quick_stop(T0 + MS)
    assert code(dev, ROLL_ACTUATOR) == ZERO_CODE


# --- feedback ------------------------------------------------------------------------------
def test_counter_speed_and_position_across_the_wrap(tmp_path: Path) -> None:
    """50 rad/s polled at 1 kHz: the filtered speed within 0.5 rad/s (one count per poll is
    1.53 rad/s of quantisation, the 5 ms filter takes it down) and the position within one
    count, while the 32-bit counter wraps."""
    dev = rig_device(tmp_path)
    start = (1 << 32) - 3000                     # wraps after about 0.09 s
    dev.set_count(MOTOR_COUNTER, start)
    drive = AnalogDrive(config(dev, speed_filter_tau_s=0.005))
    drive.open(T0)
    speed = 50.0
    per_rad = 4096.0 / (2.0 * math.pi)
    for i in range(1, 201):
        t = i * MS
        dev.set_count(MOTOR_COUNTER, start + round(speed * (t / NS) * per_rad))
        fb = drive.poll(T0 + t)
    assert fb.problems == ()
    assert fb.velocity_rad_s == pytest.approx(speed, abs=0.5)
    expected = (start + speed * 0.2 * per_rad) / per_rad
    assert fb.position_rad == pytest.approx(expected, abs=1.0 / per_rad)
    assert fb.stamp_ns == T0 + 200 * MS
    assert (start + round(speed * 0.2 * per_rad)) % (1 << 32) < 10_000     # it did wrap


def test_counter_speed_reverses_with_negative_counts_per_rev(tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    drive = AnalogDrive(config(dev, counts_per_rev=-1000.0, speed_filter_tau_s=0.0))
    drive.open(T0)
    dev.set_count(MOTOR_COUNTER, 100)                 # 100 counts in 10 ms, unfiltered
    fb = drive.poll(T0 + 10 * MS)
    assert fb.velocity_rad_s == pytest.approx(-0.1 * 2.0 * math.pi / 0.01)
    assert fb.position_rad == pytest.approx(-0.1 * 2.0 * math.pi)
    assert drive.poll(T0 + 10 * MS).velocity_rad_s == fb.velocity_rad_s   # same now_ns


def test_lvdt_feedback_through_the_lead(tmp_path: Path) -> None:
    """The piston at 12.3 mm (LVDT 4 mm/V, 0.1 V at centre) is 15.457 rad of the motor on a
    5 mm lead; moving at 10 mm/s it is 12.566 rad/s. Tolerances: 1.25 um per ADC code is
    1.6 mrad; the speed within 0.5 rad/s after 0.3 s with a 20 ms filter."""
    dev = rig_device(tmp_path)
    m_per_v, offset_v = 0.004, 0.1
    x0, rate = 0.0123, 0.01
    dev.set_input_volts(LVDT_LEFT, x0 / m_per_v + offset_v)
    drive = AnalogDrive(config(dev, feedback='lvdt', lvdt_device_dir=str(dev.dir),
                               lvdt_channel=LVDT_LEFT, lvdt_m_per_v=m_per_v,
                               lvdt_offset_v=offset_v, lead_m_per_rev=0.005,
                               speed_filter_tau_s=0.02, counter_path=''))
    drive.open(T0)
    fb = drive.poll(T0)
    assert fb.position_rad == pytest.approx(15.4566358618, abs=2e-3)
    for i in range(1, 301):
        x = x0 + rate * i * 1e-3
        dev.set_input_volts(LVDT_LEFT, x / m_per_v + offset_v)
        fb = drive.poll(T0 + i * MS)
    assert fb.velocity_rad_s == pytest.approx(rate / 0.005 * 2.0 * math.pi, abs=0.5)
    assert fb.position_rad == pytest.approx((x0 + rate * 0.3) / 0.005 * 2 * math.pi, abs=2e-3)


def test_feedback_file_vanishes_then_returns(tmp_path: Path) -> None:
    dev, drive = opened(tmp_path)
    dev.set_count(MOTOR_COUNTER, 4096)
    good = drive.poll(T0 + 10 * MS)
    f = dev.counter_file(MOTOR_COUNTER)
    dev.inject(f, 'missing')
    held = drive.poll(T0 + 40 * MS)                  # failing 30 ms < 50 ms: tolerated
    assert held.problems == () and held.position_rad == good.position_rad
    assert held.stamp_ns == T0 + 10 * MS             # the last good reading's time
    stale = drive.poll(T0 + 70 * MS)                 # 60 ms > 50 ms
    assert len(stale.problems) == 1 and 'feedback stale' in stale.problems[0]
    assert 'No such file' in stale.problems[0]
    assert drive.read_errors == 2
    dev.set_count(MOTOR_COUNTER, 8192)               # kept while missing, put on healing
    dev.heal(f)
    back = drive.poll(T0 + 80 * MS)
    assert back.problems == () and back.position_rad == pytest.approx(4.0 * math.pi)
    assert back.stamp_ns == T0 + 80 * MS


def test_zero_timeout_reports_every_failed_read(tmp_path: Path) -> None:
    dev, drive = opened(tmp_path, feedback_timeout_s=0.0)
    dev.inject(dev.counter_file(MOTOR_COUNTER), 'garbage')
    assert 'not an integer' in drive.poll(T0 + MS).problems[0]


# --- faults --------------------------------------------------------------------------------
def test_fault_line_latches_and_reset_recovers(tmp_path: Path) -> None:
    dev, drive = opened(tmp_path)
    drive.enable(T0, 0.5)
    drive.set_velocity(150.0, T0)
    dev.set_gpio(DRIVE_FAULT, True)
    fb = drive.poll(T0 + MS)
    assert fb.state == 'fault' and not fb.enabled
    assert any('fault input' in p and 'active' in p for p in fb.problems)
    assert code(dev) == ZERO_CODE and dev.gpio(DRIVE_ENABLE) is False     # taken away
    with pytest.raises(DriveError, match='fault_reset first'):
        drive.enable(T0 + MS, 0.5)
    with pytest.raises(DriveError, match='still active'):
        drive.fault_reset(T0 + MS, 0.5)
    dev.set_gpio(DRIVE_FAULT, False)
    latched = drive.poll(T0 + 2 * MS)
    assert latched.state == 'fault' and latched.problems == (
        'drive fault latched: fault_reset to clear it',)
    drive.fault_reset(T0 + 2 * MS, 0.5)
    assert drive.poll(T0 + 3 * MS).state == 'disabled'
    drive.enable(T0 + 3 * MS, 0.5)
    drive.set_velocity(20.0, T0 + 3 * MS)
    fb = drive.poll(T0 + 4 * MS)
    assert fb.enabled and fb.problems == () and dev.gpio(DRIVE_ENABLE) is True
    drive.fault_reset(T0 + 4 * MS, 0.5)              # nothing to do when not in fault
    assert drive.state == 'enabled'


def test_enable_refused_with_the_fault_line_active(tmp_path: Path) -> None:
    dev, drive = opened(tmp_path)
    dev.set_gpio(DRIVE_FAULT, True)
    with pytest.raises(DriveError, match='is active'):
        drive.enable(T0, 0.5)
    assert drive.state == 'fault' and dev.gpio(DRIVE_ENABLE) is False


def test_ready_line_active_low_and_fault_at_open(tmp_path: Path) -> None:
    dev = rig_device(tmp_path)
    dev.set_gpio(DRIVE_FAULT, True)                  # a ready output: 1 is healthy
    drive = AnalogDrive(config(dev, fault_active_low=True))
    drive.open(T0)
    drive.enable(T0, 0.5)
    dev.set_gpio(DRIVE_FAULT, False)                 # not ready
    assert drive.poll(T0 + MS).state == 'fault'
    again = AnalogDrive(config(dev, fault_active_low=True))
    again.open(T0)
    assert again.state == 'fault'                    # in fault from the start


def test_fault_input_unreadable_is_a_problem(tmp_path: Path) -> None:
    dev, drive = opened(tmp_path)
    dev.inject(dev.gpio_file(DRIVE_FAULT), 'garbage')
    fb = drive.poll(T0 + MS)
    assert fb.problems and 'fault input unreadable' in fb.problems[0]
    assert fb.state == 'disabled'                    # unknown, not latched
    with pytest.raises(DriveError, match='fault input unreadable'):
        drive.enable(T0 + MS, 0.5)
    dev.heal(dev.gpio_file(DRIVE_FAULT))
    assert drive.poll(T0 + 2 * MS).problems == ()


def test_no_fault_line_configured(tmp_path: Path) -> None:
    dev, drive = opened(tmp_path, fault_path='')
    drive.enable(T0, 0.5)
    assert drive.poll(T0 + MS).problems == ()


def test_dac_write_failure_is_raised_and_polled_until_a_write_succeeds(tmp_path: Path) -> None:
    dev, drive = opened(tmp_path)
    drive.enable(T0, 0.5)
    out = dev.output_file(SPEED_COMMAND)
    dev.inject(out, 'directory')
    with pytest.raises(DriveError, match='cannot write'):
        drive.set_velocity(30.0, T0 + MS)
    fb = drive.poll(T0 + 2 * MS)
    assert any(p.startswith('command write failed') for p in fb.problems)
    assert drive.write_errors == 1
    with pytest.raises(DriveError, match='stop incomplete'):
        drive.quick_stop(T0 + 2 * MS)                # the enable still goes low
    assert dev.gpio(DRIVE_ENABLE) is False
    dev.heal(out)
    drive.enable(T0 + 3 * MS, 0.5)
    drive.set_velocity(30.0, T0 + 3 * MS)
    assert drive.poll(T0 + 4 * MS).problems == ()


def test_enable_line_dropped_from_outside_is_a_problem(tmp_path: Path) -> None:
    dev, drive = opened(tmp_path)
    drive.enable(T0, 0.5)
    dev.set_gpio(DRIVE_ENABLE, False)                # e.g. an e-stop chain on the line
    fb = drive.poll(T0 + MS)
    assert fb.problems == (f'enable line {dev.gpio_file(DRIVE_ENABLE)} reads off',)
