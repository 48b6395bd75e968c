"""The LVDT driver's core: calibration, parameters, every fault class, recovery, the
diagnostics (the device readers: test_io_readers.py)."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pytest

from his_control.core.errors import ConfigError, SampleError
from his_control.core.lvdt.calibration import Calibration, CalibrationParams
from his_control.core.lvdt.checks import FAULTS, LvdtChecker, LvdtVerdict
from his_control.core.lvdt.diagnostics import RateMeter, diagnostic_summary
from his_control.core.lvdt.params import LvdtDriverParams, resolve_side
from his_control.core.params import from_flat, load_node_yaml
from his_control.core.rig_description import load_node_config
from his_control.core.units import NS
from his_control.sim.lvdt_sensor import LvdtFaultParams, LvdtSensorSim, LvdtSimParams
from his_control.sim.rig import SimRigParams

CONFIG = Path(__file__).resolve().parents[2] / 'config'
PERIOD_NS = NS // 200          # the sim's 200 Hz
T0_NS = 1_000 * NS             # an arbitrary start: nothing may depend on t = 0


def checker(**kw: object) -> LvdtChecker:
    """A checker with default parameters except ``kw``, started at T0_NS."""
    return LvdtChecker(LvdtDriverParams(**kw), T0_NS)  # type: ignore[arg-type]


def run(chk: LvdtChecker, volts: Iterable[float], start: int = 0) -> list[LvdtVerdict]:
    """Feed readings at 200 Hz from sample index ``start``; the verdicts."""
    return [chk.update(v, T0_NS + (start + i) * PERIOD_NS) for i, v in enumerate(volts)]


def ramp(n: int, v0: float = 1.0, step_v: float = 0.01) -> list[float]:
    """Noise-free readings that change by ``step_v`` per sample (never stuck, never a spike)."""
    return [v0 + step_v * i for i in range(n)]


def statuses(verdicts: Sequence[LvdtVerdict]) -> list[str]:
    return [v.status for v in verdicts]


# --- calibration ---------------------------------------------------------------------------
@pytest.mark.parametrize('gain, offset', [(0.01, 0.0), (0.01, 0.3), (-0.02, -1.0),
                                          (0.004, 2.5)])
def test_linear_calibration_round_trips(gain: float, offset: float) -> None:
    cal = Calibration(CalibrationParams(gain_m_per_v=gain, offset_v=offset))
    volts = np.linspace(-10.0, 10.0, 41)
    for v in volts:
        assert cal.to_m(v) == pytest.approx(gain * (v - offset), rel=1e-12, abs=1e-15)
        assert cal.to_v(cal.to_m(v)) == pytest.approx(v, abs=1e-12)
    for z in np.linspace(cal.to_m(-8.0), cal.to_m(8.0), 17):
        assert cal.to_m(cal.to_v(z)) == pytest.approx(z, abs=1e-14)


def test_linear_calibration_matches_the_simulated_sensor() -> None:
    sim = LvdtSimParams(noise_std_v=0.0)
    sensor = LvdtSensorSim(sim, np.random.default_rng(0))
    cal = Calibration(LvdtDriverParams().calibration)
    for z in (-0.1, -0.0123, 0.0, 0.047, 0.1):
        v = sensor.sample(z)
        assert v is not None
        assert cal.to_m(v) == pytest.approx(z, abs=1e-14)


def test_polynomial_calibration_round_trips() -> None:
    coeffs = [1e-5, 2e-5, 0.01, 0.001]   # slope 3e-5 v^2 + 4e-5 v + 0.01 > 0 everywhere
    cal = Calibration(CalibrationParams(model='polynomial', polynomial_v_to_m=coeffs))
    for v in np.linspace(-10.5, 10.5, 43):
        assert cal.to_m(v) == pytest.approx(np.polyval(coeffs, v), rel=1e-13, abs=1e-16)
        assert cal.to_v(cal.to_m(v)) == pytest.approx(v, abs=1e-10)
    for z in np.linspace(cal.to_m(-10.0), cal.to_m(10.0), 21):
        assert cal.to_m(cal.to_v(z)) == pytest.approx(z, abs=1e-13)


def test_first_order_polynomial_equals_linear() -> None:
    poly = Calibration(CalibrationParams(model='polynomial', polynomial_v_to_m=[0.01, -0.003]))
    lin = Calibration(CalibrationParams(gain_m_per_v=0.01, offset_v=0.3))
    for v in (-9.0, -0.5, 0.0, 0.3, 7.7):
        assert poly.to_m(v) == pytest.approx(lin.to_m(v), abs=1e-15)
        assert poly.to_v(lin.to_m(v)) == pytest.approx(v, abs=1e-12)


def test_to_v_refuses_a_displacement_beyond_the_adc_range() -> None:
    cal = Calibration(CalibrationParams())
    with pytest.raises(SampleError):
        cal.to_v(0.2)   # 20 V at 100 V/m, the ADC reads +/-10.5 V
    poly = Calibration(CalibrationParams(model='polynomial',
                                         polynomial_v_to_m=[1e-5, 0.0, 0.01, 0.0]))
    with pytest.raises(SampleError):
        poly.to_v(poly.to_m(10.5) + 1e-3)


@pytest.mark.parametrize('coeffs, reason', [
    ([1e-3, 0.0, -0.01, 0.0], 'not monotonic'),   # slope zero at +/-1.83 V
    ([-1e-3, 0.0, 0.0], 'not monotonic'),          # a parabola: its vertex at 0 V
    ([0.5], 'coefficients'),
    ([0.0, 0.5], 'constant'),
    ([1e-6] * 9, 'coefficients'),
])
def test_a_bad_polynomial_is_refused(coeffs: list[float], reason: str) -> None:
    with pytest.raises(ConfigError, match=reason):
        CalibrationParams(model='polynomial', polynomial_v_to_m=coeffs)


def test_a_polynomial_monotonic_only_outside_full_scale_is_accepted() -> None:
    # Slope zero at +/-18.3 V: outside +/-10.5 V, so the calibration is usable.
    CalibrationParams(model='polynomial', polynomial_v_to_m=[1e-3, 0.0, -0.01 * 100, 0.0],
                      full_scale_v=10.5)
    with pytest.raises(ConfigError, match='not monotonic'):
        CalibrationParams(model='polynomial', polynomial_v_to_m=[1e-3, 0.0, -1.0, 0.0],
                          full_scale_v=20.0)


# --- parameters ----------------------------------------------------------------------------
def test_defaults_match_the_simulated_rig() -> None:
    sim = from_flat(SimRigParams, load_node_config(CONFIG / 'sim_rig.yaml', 'sim_rig'))
    p = LvdtDriverParams()
    assert 1.0 / p.calibration.gain_m_per_v == pytest.approx(sim.lvdt.sensitivity_v_per_m)
    assert p.calibration.offset_v == sim.lvdt.offset_v
    assert p.stroke_m == sim.lvdt.stroke_m
    assert p.calibration.full_scale_v >= sim.lvdt.rail_v
    assert p.sample_rate_hz == sim.publish_rate_hz
    # The noise must sit between the stuck tolerance and the spike threshold.
    noise_m = sim.lvdt.noise_std_v * p.calibration.gain_m_per_v
    assert p.stuck_tolerance_m < noise_m / 5.0
    assert p.spike_threshold_m > 30.0 * noise_m


@pytest.mark.parametrize('node, side', [('lvdt_left', 'left'), ('lvdt_right', 'right')])
def test_config_file_sections_load(node: str, side: str) -> None:
    p = from_flat(LvdtDriverParams, load_node_yaml(CONFIG / 'lvdt_driver.yaml', node))
    assert p.side == side
    assert resolve_side(p.side, node) == side
    default = dataclasses.replace(LvdtDriverParams(), side=side, iio=p.iio, serial=p.serial)
    assert p == default


@pytest.mark.parametrize('kw, reason', [
    ({'stuck_tolerance_m': 0.02}, 'stuck_tolerance_m'),
    ({'dropout_timeout_s': 0.005}, 'dropout_timeout_s'),
    ({'stuck_time_s': 0.01}, 'stuck_time_s'),
    ({'stroke_m': 0.2}, 'stroke_m'),
    ({'stroke_m': 0.0}, 'greater than'),
    ({'recovery_samples': 0}, 'recovery_samples'),
    ({'side': 'middle'}, 'side'),
    ({'backend': 'usb'}, 'backend'),
    ({'spike_threshold_m': float('nan')}, 'finite'),
    ({'recovery_samples': 2.5}, 'integer'),
])
def test_invalid_parameters_are_refused(kw: dict[str, object], reason: str) -> None:
    with pytest.raises(ConfigError, match=reason):
        LvdtDriverParams(**kw)  # type: ignore[arg-type]


def test_nested_parameters_are_refused_with_their_dotted_name() -> None:
    with pytest.raises(ConfigError, match='calibration.gain_m_per_v'):
        from_flat(LvdtDriverParams, {'calibration.gain_m_per_v': 0.0})
    with pytest.raises(ConfigError, match='serial.line_format'):
        from_flat(LvdtDriverParams, {'serial.line_format': 'binary'})
    with pytest.raises(ConfigError, match='unknown'):
        from_flat(LvdtDriverParams, {'calibration.gain': 0.01})


def test_resolve_side() -> None:
    assert resolve_side('auto', 'lvdt_left') == 'left'
    assert resolve_side('auto', 'lvdt_right') == 'right'
    assert resolve_side('left', 'lvdt_driver') == 'left'
    assert resolve_side('right', 'lvdt_right') == 'right'
    with pytest.raises(ConfigError, match='contradicts'):
        resolve_side('right', 'lvdt_left')
    with pytest.raises(ConfigError, match='does not say'):
        resolve_side('auto', 'lvdt_driver')


# --- checker: startup and recovery -----------------------------------------------------------
@pytest.mark.parametrize('n', [1, 3, 5, 12])
def test_startup_withholds_exactly_recovery_samples(n: int) -> None:
    chk = checker(recovery_samples=n)
    out = run(chk, ramp(n + 4))
    assert statuses(out) == ['withheld'] * n + ['ok'] * 4
    assert [v.z_m for v in out[n:]] == pytest.approx([0.01 * x for x in ramp(n + 4)[n:]],
                                                     abs=1e-15)
    assert chk.state == 'ok' and chk.published == 4


def publishing(n: int = 5, **kw: object) -> LvdtChecker:
    """A checker that has passed its startup (``n`` readings fed)."""
    chk = checker(recovery_samples=n, **kw)
    run(chk, ramp(n + 1))
    assert chk.state == 'ok'
    return chk


@pytest.mark.parametrize('bad, fault', [
    (float('nan'), 'nan'), (float('inf'), 'inf'), (float('-inf'), 'inf'),
    (10.05, 'out_of_stroke'), (-10.2, 'out_of_stroke'), (11.0, 'out_of_stroke'),
    (-50.0, 'out_of_stroke'),
])
def test_a_bad_reading_is_caught_counted_and_recovered_from(bad: float, fault: str) -> None:
    n = 4
    # Start near the reading so only the intended check can fire (not the spike check).
    start = bad if math.isfinite(bad) and abs(bad) < 10.5 else 1.0
    start = max(min(start, 9.98), -9.98)
    chk = checker(recovery_samples=n)
    run(chk, [start + 0.001 * i for i in range(n + 1)])
    assert chk.state == 'ok'
    v = chk.update(bad, T0_NS + (n + 1) * PERIOD_NS)
    assert v.status == fault and v.z_m is None and not v.ok
    assert chk.state == fault and chk.active and chk.fault == fault
    assert chk.counts[fault] == 1
    assert sum(chk.counts.values()) == 1
    after = run(chk, [start + 0.001 * (n + 2 + i) for i in range(n + 2)], start=n + 2)
    assert statuses(after) == ['withheld'] * n + ['ok'] * 2
    assert chk.state == 'ok' and chk.counts[fault] == 1


def test_a_reading_beyond_full_scale_is_out_of_stroke_even_if_it_maps_inside() -> None:
    # z = 0.01 v - b v^3, its slope zero at 12 V: monotonic on +/-10.5 V, folding back beyond,
    # so 20 V would read 0.015 m, inside the stroke. The ADC cannot read 20 V: refuse it.
    b = 0.01 / (3.0 * 12.0 ** 2)
    cal = CalibrationParams(model='polynomial', polynomial_v_to_m=[-b, 0.0, 0.01, 0.0])
    chk = checker(calibration=cal, stroke_m=0.07, recovery_samples=1)
    assert abs(chk.calibration.to_m(20.0)) < 0.07
    run(chk, [1.4, 1.5])
    assert chk.state == 'ok'
    assert chk.update(20.0, T0_NS + 2 * PERIOD_NS).status == 'out_of_stroke'


def test_a_reading_at_the_stroke_end_is_published() -> None:
    chk = publishing(spike_threshold_m=0.02)
    volts = [2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 9.5, 9.99, 10.0, 0.0]
    out = run(chk, volts, start=6)
    assert statuses(out)[:-1] == ['ok'] * (len(volts) - 1)
    assert out[-2].z_m == pytest.approx(0.1, abs=1e-15)
    # 10 V -> 0 V is a 0.1 m jump in one sample: a spike.
    assert out[-1].status == 'spike'


def test_a_fault_during_recovery_restarts_the_count() -> None:
    n = 5
    chk = publishing(n)
    run(chk, [float('nan')], start=10)
    run(chk, ramp(3, 1.06), start=11)
    assert chk.recovery_left == n - 3
    run(chk, [float('inf')], start=14)
    out = run(chk, ramp(n + 1, 1.09), start=15)
    assert statuses(out) == ['withheld'] * n + ['ok']
    assert chk.counts['nan'] == 1 and chk.counts['inf'] == 1


# --- checker: spikes -----------------------------------------------------------------------
def test_a_single_outlier_never_reaches_the_output() -> None:
    chk = publishing(5)
    volts = ramp(40, 1.0)
    volts[20] += 2.0      # the simulator's spike: 2 V = 20 mm
    out = run(chk, volts, start=6)
    assert out[20].status == 'spike'
    assert chk.counts['spike'] == 1
    published = [(i, v.z_m) for i, v in enumerate(out) if v.ok]
    assert 20 not in [i for i, _ in published]
    assert all(z == pytest.approx(0.01 * (1.0 + 0.01 * i), abs=1e-15) for i, z in published)
    # The reading after the outlier is sane again (close to the last good one): withheld once
    # per recovery sample, then publishing resumes.
    assert statuses(out[21:27]) == ['withheld'] * 5 + ['ok']


@pytest.mark.parametrize('burst', [1, 2, 3, 4, 5, 6])
def test_an_outlier_burst_no_longer_than_recovery_never_leaks(burst: int) -> None:
    n = 5
    chk = publishing(n)
    volts = ramp(60, 1.0)
    truth = [0.01 * v for v in volts]
    for i in range(burst):
        volts[20 + i] -= 3.0     # a run of outliers, consistent with each other
    out = run(chk, volts, start=6)
    leaked = [(i, v.z_m) for i, v in enumerate(out)
              if v.ok and v.z_m is not None and abs(v.z_m - truth[i]) > 1e-9]
    assert leaked == []
    assert chk.counts['spike'] >= 1
    assert out[-1].ok   # and the sensor comes back


def test_a_lasting_level_change_is_accepted_after_recovery() -> None:
    n = 5
    chk = publishing(n)
    out = run(chk, [1.0 + 0.001 * i for i in range(5)] + [3.5 + 0.001 * i for i in range(20)],
              start=6)
    assert out[5].status == 'spike'
    assert statuses(out[6:6 + n]) == ['withheld'] * n
    assert out[6 + n].ok and out[6 + n].z_m == pytest.approx(0.01 * (3.5 + 0.001 * (n + 1)))
    assert chk.counts['spike'] == 1


def test_alternating_outliers_keep_the_sensor_off() -> None:
    chk = publishing(3)
    volts = [1.0 + (2.0 if i % 2 else 0.0) + 0.001 * i for i in range(40)]
    out = run(chk, volts, start=6)
    assert not any(v.ok for v in out[1:])
    assert chk.counts['spike'] == 20


def test_jumps_below_the_threshold_are_motion() -> None:
    chk = publishing(2)
    # 9 mm per sample (0.9 V) just under the 10 mm threshold, up and down.
    volts = [0.9 * (i % 10) for i in range(40)]
    volts = [1.0 + (v if (i // 10) % 2 == 0 else 8.1 - v) for i, v in enumerate(volts)]
    out = run(chk, volts, start=3)
    assert sum(chk.counts.values()) == 0 and all(v.ok for v in out)


# --- checker: stuck ------------------------------------------------------------------------
def test_an_exactly_repeated_value_is_stuck_after_stuck_time() -> None:
    chk = publishing(5)
    run(chk, ramp(10, 1.0), start=6)
    out = run(chk, [1.5] * 150, start=16)
    periods = round(chk.params.stuck_time_s * NS / PERIOD_NS)   # 100 at the defaults
    assert statuses(out[:periods]) == ['ok'] * periods
    assert statuses(out[periods:]) == ['stuck'] * (150 - periods)
    assert chk.counts['stuck'] == 150 - periods and chk.state == 'stuck'
    after = run(chk, ramp(7, 1.6), start=166)
    assert statuses(after) == ['withheld'] * 5 + ['ok'] * 2


def test_changes_below_the_tolerance_are_stuck() -> None:
    chk = publishing(5)
    tol_v = chk.params.stuck_tolerance_m / chk.params.calibration.gain_m_per_v
    volts = [2.0 + (0.6 * tol_v if i % 2 else -0.3 * tol_v) for i in range(120)]
    out = run(chk, volts, start=6)
    assert 'stuck' in statuses(out)
    first = statuses(out).index('stuck')
    assert first == round(chk.params.stuck_time_s * NS / PERIOD_NS)


def test_changes_above_the_tolerance_and_slow_drift_are_not_stuck() -> None:
    chk = publishing(5)
    tol_v = chk.params.stuck_tolerance_m / chk.params.calibration.gain_m_per_v
    toggling = [2.0 + (1.2 * tol_v if i % 2 else 0.0) for i in range(300)]
    drifting = [2.0 + 0.3 * tol_v * i for i in range(300)]
    run(chk, toggling + drifting, start=6)
    assert chk.counts['stuck'] == 0 and chk.state == 'ok'


# --- checker: dropout and time ------------------------------------------------------------
def test_dropout_is_found_by_poll_counted_once_and_recovered_from() -> None:
    n = 5
    chk = publishing(n)
    last = T0_NS + n * PERIOD_NS
    timeout = round(chk.params.dropout_timeout_s * NS)
    assert chk.poll(last + timeout) is None
    assert chk.poll(last + timeout + 1) == 'dropout'
    assert chk.state == 'dropout' and chk.active
    assert chk.poll(last + 2 * timeout) == 'dropout'
    assert chk.counts['dropout'] == 1
    # The readings resume somewhere else: the history before the gap is not held against them.
    t = last + 3 * timeout
    out = [chk.update(3.0 + 0.01 * i, t + i * PERIOD_NS) for i in range(n + 1)]
    assert statuses(out) == ['withheld'] * n + ['ok']
    assert chk.counts['spike'] == 0 and chk.poll(t + n * PERIOD_NS) is None
    assert chk.poll(t + n * PERIOD_NS + timeout + 1) == 'dropout'
    assert chk.counts['dropout'] == 2


def test_no_reading_at_all_is_silent_not_a_dropout() -> None:
    chk = checker()
    assert chk.poll(T0_NS + 10 * NS) is None
    assert chk.silent and chk.counts['dropout'] == 0 and chk.state == 'startup'
    level, message, _ = diagnostic_summary(chk, 0.0)
    assert level == 'ERROR' and 'no reading' in message
    chk.update(1.0, T0_NS + 10 * NS)
    assert not chk.silent


def test_dropout_uses_the_receipt_clock_not_the_sample_stamps() -> None:
    chk = checker(recovery_samples=1)
    rx0 = 5 * NS    # the node clock; the stamps come from a DAQ clock near T0_NS
    for i in range(10):
        chk.update(1.0 + 0.01 * i, T0_NS + i * PERIOD_NS, rx0 + i * PERIOD_NS)
    assert chk.poll(rx0 + 10 * PERIOD_NS) is None
    assert chk.poll(rx0 + 9 * PERIOD_NS + round(chk.params.dropout_timeout_s * NS) + 1) == \
        'dropout'


def test_time_going_backwards_is_caught_and_the_new_time_line_adopted() -> None:
    n = 3
    chk = publishing(n)
    v = chk.update(1.5, T0_NS - 10 * NS)
    assert v.status == 'time_backwards' and chk.counts['time_backwards'] == 1
    out = [chk.update(1.5 + 0.01 * i, T0_NS - 10 * NS + i * PERIOD_NS) for i in range(1, n + 2)]
    assert statuses(out) == ['withheld'] * n + ['ok']
    # A reading stamped like the previous one is not going backwards.
    assert chk.update(1.6, T0_NS - 10 * NS + (n + 1) * PERIOD_NS).ok


def test_reconfigure_restarts_the_history_and_keeps_the_counters() -> None:
    chk = publishing(5)
    run(chk, [float('nan')], start=6)
    chk.reconfigure(dataclasses.replace(chk.params, recovery_samples=2))
    assert chk.state == 'startup' and chk.counts['nan'] == 1
    assert statuses(run(chk, ramp(3, 2.0), start=7)) == ['withheld', 'withheld', 'ok']


# --- checker: the simulated sensor ----------------------------------------------------------
def _drop_test_motion(n: int, lever_arm_m: float) -> np.ndarray:
    """Left-side displacement: repeated lightly damped roll oscillations, with rests between.

    0.08 rad peak at 13.27 rad/s (the rig's drop test: up to ~1 rad/s roll rate), 5 s ringing,
    then 5 s at rest (where only noise changes the reading).
    """
    t = np.arange(n) / 200.0
    phase = t % 10.0
    roll = np.where(phase < 5.0, 0.08 * np.exp(-0.77 * phase) * np.sin(13.27 * phase), 0.0)
    return lever_arm_m * np.sin(roll)


def test_default_noise_is_never_flagged() -> None:
    sim = LvdtSimParams(seed=7)
    z = _drop_test_motion(20_000, sim.lever_arm_m)
    rng = np.random.default_rng(sim.seed)
    for side_sign in (1.0, -1.0):
        sensor = LvdtSensorSim(sim, rng)
        chk = checker()
        errors = []
        for i, zi in enumerate(side_sign * z):
            v = sensor.sample(float(zi))
            assert v is not None
            verdict = chk.update(v, T0_NS + i * PERIOD_NS)
            if verdict.z_m is not None:
                errors.append(verdict.z_m - zi)
        assert chk.counts == {f: 0 for f in FAULTS}
        assert chk.published == len(z) - chk.params.recovery_samples
        # The published values are the sensor's: its noise, 0.1 mm rms.
        assert np.std(errors) == pytest.approx(1e-4, rel=0.05)
        assert abs(np.mean(errors)) < 5e-6


def test_simulated_spikes_never_reach_the_output() -> None:
    sim = LvdtSimParams(seed=3)
    sensor = LvdtSensorSim(sim, np.random.default_rng(sim.seed))
    sensor.set_fault(LvdtFaultParams(mode='spike', spike_v=2.0, spike_probability=0.05))
    z = _drop_test_motion(6_000, sim.lever_arm_m)
    chk = checker()
    injected = 0
    worst = 0.0
    for i, zi in enumerate(z):
        v = sensor.sample(float(zi))
        assert v is not None
        injected += abs(v - 100.0 * zi) > 1.0
        verdict = chk.update(v, T0_NS + i * PERIOD_NS)
        if verdict.z_m is not None:
            worst = max(worst, abs(verdict.z_m - zi))
    assert injected > 200
    assert worst < 6e-4   # 6 sigma of the noise: no 20 mm spike got through
    # One count per outlier (a run of outliers counts its first and the return from it).
    assert 0.9 * injected <= chk.counts['spike'] <= 1.1 * injected
    assert chk.published > 0.5 * len(z)


@pytest.mark.parametrize('mode', ['nan', 'inf', 'out_of_stroke', 'stuck', 'dropout'])
def test_simulated_faults_are_classified(mode: str) -> None:
    sim = LvdtSimParams(seed=11)
    sensor = LvdtSensorSim(sim, np.random.default_rng(sim.seed))
    z = _drop_test_motion(800, sim.lever_arm_m)
    chk = checker()
    stuck_periods = round(chk.params.stuck_time_s * NS / PERIOD_NS)
    seen: list[str | None] = []
    for i, zi in enumerate(z):
        if i == 400:
            sensor.set_fault(LvdtFaultParams(mode=mode))
        t = T0_NS + i * PERIOD_NS
        v = sensor.sample(float(zi))
        verdict = chk.poll(t) if v is None else chk.update(v, t).status
        if i >= 400:
            seen.append(verdict)
    assert chk.published >= 395
    bad = [s for s in seen if s not in (None, 'ok')]
    assert set(bad) == {mode}
    assert {f for f, n in chk.counts.items() if n} == {mode}
    if mode == 'stuck':
        # Frozen at the reading before the fault: stuck a stuck_time after that one.
        assert seen.index('stuck') == stuck_periods - 1
        assert len(bad) == 400 - stuck_periods + 1
    elif mode == 'dropout':
        timeout_periods = round(chk.params.dropout_timeout_s * NS / PERIOD_NS)
        assert seen.index('dropout') == timeout_periods
        assert chk.counts['dropout'] == 1
    else:
        assert seen == [mode] * 400


# --- diagnostics and rate ----------------------------------------------------------------
def test_diagnostic_summary_levels_and_values() -> None:
    chk = checker(recovery_samples=2)
    assert diagnostic_summary(chk, 0.0)[:2] == ('WARN', 'waiting for readings')
    run(chk, [1.0])
    assert diagnostic_summary(chk, 200.0)[0] == 'WARN'
    run(chk, ramp(3, 1.1), start=1)
    level, message, values = diagnostic_summary(chk, 199.5)
    assert (level, message) == ('OK', 'ok')
    assert values['sample_rate_measured_hz'] == '199.5'
    assert float(values['last_voltage_v']) == pytest.approx(1.12)
    run(chk, [9.0], start=4)
    level, message, values = diagnostic_summary(chk, 200.0)
    assert level == 'WARN' and message.startswith('spike')
    run(chk, [1.13], start=5)
    level, message, _ = diagnostic_summary(chk, 200.0)
    assert level == 'WARN' and message.startswith('recovering from spike')
    run(chk, [float('nan')], start=6)
    level, message, values = diagnostic_summary(chk, 200.0)
    assert level == 'ERROR' and message.startswith('nan')
    assert values['faults_nan'] == 1 and values['faults_spike'] == 1
    assert {f'faults_{f}' for f in FAULTS} <= set(values)


def test_rate_meter() -> None:
    meter = RateMeter(1.0)
    for i in range(400):
        meter.add(T0_NS + i * PERIOD_NS)
    now = T0_NS + 399 * PERIOD_NS
    assert meter.rate_hz(now) == pytest.approx(200.0, abs=1.0)
    assert meter.rate_hz(now + NS // 2) == pytest.approx(100.0, abs=1.0)
    assert meter.rate_hz(now + 2 * NS) == 0.0
