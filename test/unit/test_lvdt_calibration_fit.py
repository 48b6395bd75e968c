"""Calibration fitting (core/lvdt/fitting.py) and writing it into the driver's parameter file
(core/lvdt/calibration_file.py), with numbers."""
from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from his_control.core.errors import ConfigError, SampleError
from his_control.core.lvdt.calibration import Calibration, CalibrationParams
from his_control.core.lvdt.calibration_file import (PROVENANCE_MARK, calibrated_text,
                                                    write_calibration_config)
from his_control.core.lvdt.fitting import FitLimits, check_fit_for_driver, fit_calibration
from his_control.core.lvdt.params import LvdtDriverParams
from his_control.core.params import from_flat, load_node_yaml

CONFIG = Path(__file__).resolve().parents[2] / 'config' / 'lvdt_driver.yaml'
WHEN = datetime(2026, 12, 21, 10, 30, tzinfo=timezone.utc)
POSITIONS_M = np.array([0.0, 0.005, 0.010, -0.005, -0.010, 0.020, -0.020])


def volts_of(z: np.ndarray, gain: float = 0.0123, offset: float = 0.37) -> np.ndarray:
    """The volts a linear sensor z = gain (v - offset) reads at z."""
    return z / gain + offset


# --- fitting ------------------------------------------------------------------------------
def test_a_known_line_is_recovered_in_the_drivers_convention() -> None:
    v = volts_of(POSITIONS_M)
    fit = fit_calibration(v, POSITIONS_M)
    assert fit.model == 'linear'
    assert fit.gain_m_per_v == pytest.approx(0.0123, abs=1e-9)
    assert fit.offset_v == pytest.approx(0.37, abs=1e-9)
    assert fit.max_residual_m < 1e-12 and fit.rms_residual_m < 1e-12
    # The driver's own conversion with these parameters gives the positions back.
    cal = Calibration(fit.params())
    assert [cal.to_m(x) for x in v] == pytest.approx(list(POSITIONS_M), abs=1e-9)
    # The polynomial field holds the same line (switching the model changes nothing).
    assert fit.polynomial_v_to_m == pytest.approx([0.0123, -0.0123 * 0.37], abs=1e-12)


def test_an_inverted_sensor_gives_a_negative_gain() -> None:
    fit = fit_calibration(volts_of(POSITIONS_M, gain=-0.01, offset=-1.5), POSITIONS_M)
    assert fit.gain_m_per_v == pytest.approx(-0.01, abs=1e-9)
    assert fit.offset_v == pytest.approx(-1.5, abs=1e-9)


def test_noise_gives_residuals_of_its_size() -> None:
    rng = np.random.default_rng(3)
    z = np.linspace(-0.04, 0.04, 41)
    noise_m = 2e-5
    v = volts_of(z + rng.normal(0.0, noise_m, z.size))
    fit = fit_calibration(v, z)
    assert fit.gain_m_per_v == pytest.approx(0.0123, rel=2e-3)
    assert fit.offset_v == pytest.approx(0.37, abs=5e-3)
    assert 0.5 * noise_m < fit.rms_residual_m < 1.5 * noise_m
    assert fit.max_residual_m <= 4 * noise_m
    assert len(fit.residuals_m) == z.size
    # Residuals are fit minus measured, point by point.
    assert fit.residuals_m == pytest.approx([fit.to_m(x) - p for x, p in zip(v, z)],
                                            abs=1e-15)


def test_residual_tolerances_refuse_a_poor_fit() -> None:
    z = np.linspace(-0.04, 0.04, 9)
    v = volts_of(z)
    v[4] += 0.03 / 0.0123 * 1e-3 * 10     # point 5 off by about 0.3 mm
    with pytest.raises(SampleError, match=r'largest residual .* \(point 5'):
        fit_calibration(v, z)
    fit = fit_calibration(v, z, FitLimits(max_residual_m=1e-3, max_rms_m=1e-3))
    assert 2e-4 < fit.max_residual_m < 1e-3
    with pytest.raises(SampleError, match='rms residual'):
        fit_calibration(v, z, FitLimits(max_residual_m=1e-3, max_rms_m=5e-5))


def test_polynomial_orders() -> None:
    z_true = np.linspace(-0.05, 0.05, 11)
    coeffs = [2e-5, 0.0, 0.01, 1e-3]               # z = 2e-5 v^3 + 0.01 v + 1e-3
    v = np.linspace(-5.0, 5.0, 11)
    z = np.polyval(coeffs, v)
    del z_true
    with pytest.raises(SampleError, match='residual'):
        fit_calibration(v, z)                      # a line misses the cubic by > 0.1 mm
    fit = fit_calibration(v, z, FitLimits(order=3))
    assert fit.model == 'polynomial'
    assert fit.polynomial_v_to_m == pytest.approx(coeffs, abs=1e-9)
    assert fit.values() == {'model': 'polynomial', 'polynomial_v_to_m': fit.polynomial_v_to_m}
    params = check_fit_for_driver(fit, CalibrationParams(full_scale_v=10.5), 0.1)
    assert params.model == 'polynomial' and params.full_scale_v == 10.5
    # Order 2 of a line: the extra term comes out (near) zero.
    line = fit_calibration(v, 0.01 * v, FitLimits(order=2))
    assert line.polynomial_v_to_m == pytest.approx([0.0, 0.01, 0.0], abs=1e-12)


def test_too_few_points_and_repeated_positions() -> None:
    with pytest.raises(SampleError, match='at least 3'):
        fit_calibration([0.0, 1.0], [0.0, 0.01])
    with pytest.raises(SampleError, match='at least 5'):
        fit_calibration([0.0, 1.0, 2.0, 3.0], [0.0, 0.01, 0.02, 0.03], FitLimits(order=3))
    with pytest.raises(SampleError, match='measured twice'):
        fit_calibration([0.0, 1.0, 1.01, 2.0], [0.0, 0.01, 0.01, 0.02])
    with pytest.raises(SampleError, match='voltages but'):
        fit_calibration([0.0, 1.0, 2.0], [0.0, 0.01])
    with pytest.raises(SampleError, match='does not respond'):
        fit_calibration([1.0, 1.0, 1.0], [0.0, 0.01, 0.02])


def test_non_finite_values_are_refused() -> None:
    for v, z, what in (([0.0, float('nan'), 2.0], [0.0, 0.01, 0.02], 'volts: point 2'),
                       ([0.0, 1.0, 2.0], [0.0, 0.01, float('inf')], 'positions: point 3')):
        with pytest.raises(SampleError, match=what):
            fit_calibration(v, z)


def test_non_monotonic_points_and_fits_are_refused() -> None:
    # Points that fold back (a core beyond its linear range): refused as such.
    v = [-2.0, -1.0, 0.0, 1.0, 2.0, 3.0]
    z = [-0.02, -0.01, 0.0, 0.01, 0.02, 0.015]
    with pytest.raises(SampleError, match='not monotonic: points 5 .* and 6'):
        fit_calibration(v, z, FitLimits(order=2, max_residual_m=0.1, max_rms_m=0.1))
    # Monotonic points whose quadratic fit turns inside the measured range.
    v2 = [0.0, 1.0, 2.0, 3.0, 4.0, 4.1]
    z2 = [0.0, 0.01, 0.0199, 0.0201, 0.0202, 0.0203]
    with pytest.raises(SampleError, match='fit is not monotonic between 0 V and 4.1 V'):
        fit_calibration(v2, z2, FitLimits(order=2, max_residual_m=0.1, max_rms_m=0.1))


def test_a_short_span_is_a_warning_only() -> None:
    z = np.array([-0.002, -0.001, 0.0, 0.001, 0.002])
    fit = fit_calibration(volts_of(z), z, FitLimits(stroke_m=0.1, min_span_fraction=0.25))
    assert fit.span_fraction == pytest.approx(0.02)
    assert len(fit.warnings) == 1 and 'extrapolated' in fit.warnings[0]
    wide = np.linspace(-0.05, 0.05, 5)
    assert fit_calibration(volts_of(wide), wide).warnings == []


def test_a_fit_the_driver_would_refuse() -> None:
    # A steep polynomial that needs more than the ADC's range for the stroke.
    v = np.linspace(-1.0, 1.0, 6)
    fit = fit_calibration(v, 1e-3 * v)
    with pytest.raises(SampleError, match='driver would refuse'):
        check_fit_for_driver(fit, CalibrationParams(full_scale_v=10.5), 0.1)
    # A polynomial monotonic where measured but turning inside +/- full_scale_v.
    v = np.linspace(0.0, 4.0, 6)
    z = np.polyval([-1e-4, 0.01, 0.0], v)       # slope zero at 50 V: fine on +/-10.5 V
    fit = fit_calibration(v, z, FitLimits(order=2))
    check_fit_for_driver(fit, CalibrationParams(full_scale_v=10.5), 0.04)
    with pytest.raises(SampleError, match='not monotonic'):
        check_fit_for_driver(fit, CalibrationParams(full_scale_v=60.0), 0.04)


# --- writing the driver's parameter file -------------------------------------------------
def test_the_written_file_changes_only_that_nodes_calibration(tmp_path: Path) -> None:
    fit = fit_calibration(volts_of(POSITIONS_M), POSITIONS_M)
    out = tmp_path / 'new.yaml'
    written = write_calibration_config(CONFIG, 'lvdt_left', fit, out, tool='tool 1.0',
                                       when=WHEN)
    assert written.path == out and written.backup is None and written.comments_kept
    left = from_flat(LvdtDriverParams, load_node_yaml(out, 'lvdt_left'))
    assert left.calibration.model == 'linear'
    assert left.calibration.gain_m_per_v == pytest.approx(0.0123, abs=1e-12)
    assert left.calibration.offset_v == pytest.approx(0.37, abs=1e-12)
    assert left.calibration.full_scale_v == 10.5                # the ADC's, kept
    before = load_node_yaml(CONFIG, 'lvdt_left')
    after = load_node_yaml(out, 'lvdt_left')
    assert {k: v for k, v in after.items() if not k.startswith('calibration.')} == \
        {k: v for k, v in before.items() if not k.startswith('calibration.')}
    assert load_node_yaml(out, 'lvdt_right') == load_node_yaml(CONFIG, 'lvdt_right')
    text = out.read_text()
    src = CONFIG.read_text()
    # Every line of the source outside the left calibration section is still there.
    assert src.splitlines()[:19] == text.splitlines()[:19]
    assert src.splitlines()[-27:] == text.splitlines()[-27:]
    assert f'{PROVENANCE_MARK}tool 1.0 on 2026-12-21T10:30:00+00:00:' in text
    assert 'linear fit of 7 points, -20..20 mm' in text
    assert '# 1 / (100 V/m)' not in text            # a comment on the old gain goes
    assert '# linear or polynomial' in text          # one on an unchanged value stays


def test_rewriting_replaces_the_old_provenance(tmp_path: Path) -> None:
    fit = fit_calibration(volts_of(POSITIONS_M), POSITIONS_M)
    first = tmp_path / 'a.yaml'
    write_calibration_config(CONFIG, 'lvdt_left', fit, first, tool='tool 1.0', when=WHEN)
    text, kept = calibrated_text(first, 'lvdt_left', fit, ['# calibrated by tool 2.0'])
    assert kept and text.count(PROVENANCE_MARK) == 1 and 'tool 2.0' in text


def test_never_overwrites_without_force_and_keeps_a_backup_with_it(tmp_path: Path) -> None:
    fit = fit_calibration(volts_of(POSITIONS_M), POSITIONS_M)
    out = tmp_path / 'new.yaml'
    out.write_text('keep me\n')
    with pytest.raises(ConfigError, match='exists'):
        write_calibration_config(CONFIG, 'lvdt_left', fit, out, tool='t')
    assert out.read_text() == 'keep me\n' and sorted(tmp_path.iterdir()) == [out]
    written = write_calibration_config(CONFIG, 'lvdt_left', fit, out, tool='t', force=True,
                                       when=WHEN)
    assert written.backup == tmp_path / 'new.yaml.20261221T103000Z.bak'
    assert written.backup.read_text() == 'keep me\n'
    again = write_calibration_config(CONFIG, 'lvdt_left', fit, out, tool='t', force=True,
                                     when=WHEN)
    assert again.backup == tmp_path / 'new.yaml.20261221T103000Z_2.bak'   # none replaced
    assert written.backup.read_text() == 'keep me\n'


def test_refusals_write_nothing(tmp_path: Path) -> None:
    fit = fit_calibration(volts_of(POSITIONS_M), POSITIONS_M)
    with pytest.raises(ConfigError, match='no section for node lvdt_middle'):
        write_calibration_config(CONFIG, 'lvdt_middle', fit, tmp_path / 'x.yaml', tool='t')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('lvdt_left: [\n')
    with pytest.raises(ConfigError, match='cannot read parameter file'):
        write_calibration_config(bad, 'lvdt_left', fit, tmp_path / 'x.yaml', tool='t')
    # A calibration the driver refuses (the stroke needs more than the ADC's range).
    v = np.linspace(-1.0, 1.0, 6)
    steep = fit_calibration(v, 1e-3 * v)
    with pytest.raises(SampleError, match='driver would refuse'):
        write_calibration_config(CONFIG, 'lvdt_left', steep, tmp_path / 'x.yaml', tool='t')
    assert sorted(p.name for p in tmp_path.iterdir()) == ['bad.yaml']


def test_a_layout_the_edit_does_not_understand_is_dumped_whole(tmp_path: Path) -> None:
    src = tmp_path / 'flow.yaml'
    src.write_text('{lvdt_left: {ros__parameters: {side: left, calibration: '
                   '{model: linear, gain_m_per_v: 0.01}}}}\n')
    fit = fit_calibration(volts_of(POSITIONS_M), POSITIONS_M)
    out = tmp_path / 'out.yaml'
    written = write_calibration_config(src, 'lvdt_left', fit, out, tool='t')
    assert not written.comments_kept
    assert out.read_text().startswith('# lvdt_left: calibration rewritten')
    p = from_flat(LvdtDriverParams, load_node_yaml(out, 'lvdt_left'))
    assert p.side == 'left' and p.calibration.offset_v == pytest.approx(0.37, abs=1e-12)
