"""Fit an LVDT calibration from measured (volts, position) points, with the checks that
decide whether it may be used.

The result is in the driver's own form (:class:`~his_control.core.lvdt.calibration
.CalibrationParams`): order 1 gives ``model: linear`` with ``z = gain_m_per_v (v -
offset_v)``, so a least-squares line ``z = s v + c`` becomes ``gain_m_per_v = s``,
``offset_v = -c / s``; a higher order gives ``model: polynomial`` with
``polynomial_v_to_m`` highest power first (``numpy.polyval`` order).

A fit is refused (:class:`SampleError` for the points, :class:`ConfigError` for the limits)
with the reason when: a value is not finite; there are fewer than ``order + 2`` points (a
fit through ``order + 1`` points has no residual to judge it by); two points share a
position; the points, ordered by voltage, do not move one way; the fit's slope changes sign
between the lowest and the highest voltage measured; the largest or the rms residual
exceeds its tolerance. Points spanning less than ``min_span_fraction`` of the stroke are
a warning only: the calibration is then extrapolated over most of the stroke.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from his_control.core.errors import ConfigError, SampleError
from his_control.core.lvdt.calibration import (MAX_POLYNOMIAL_DEGREE, Calibration,
                                               CalibrationParams)
from his_control.core.params import Params, param

#: Points on which the fit's slope is checked between the lowest and highest voltage.
_SLOPE_GRID = 1001
#: Two positions closer than this (m) are the same position.
_SAME_POSITION_M = 1e-9


@dataclass(frozen=True)
class FitLimits(Params):
    """What a calibration fit must meet to be used."""

    order: int = param(1, 'polynomial order: 1 is linear (gain and offset)',
                       lo=1, hi=MAX_POLYNOMIAL_DEGREE)
    max_residual_m: float = param(1e-4, 'largest |fit - measured position| accepted',
                                  lo=0.0, lo_open=True, hi=0.1)
    max_rms_m: float = param(1e-4, 'rms of the residuals accepted', lo=0.0, lo_open=True,
                             hi=0.1)
    stroke_m: float = param(0.1, 'the driver\'s measuring range either side of zero',
                            lo=0.0, lo_open=True, hi=2.0)
    min_span_fraction: float = param(0.25, 'points spanning less than this fraction of the '
                                     'stroke (2 stroke_m) give a warning', lo=0.0, hi=1.0)


@dataclass(frozen=True)
class CalibrationFit:
    """A fit that passed the checks: the driver's parameters, residuals, warnings."""

    model: str
    gain_m_per_v: float
    offset_v: float
    polynomial_v_to_m: list[float]
    volts: list[float]
    positions_m: list[float]
    residuals_m: list[float]          # fit minus measured, per point, in the given order
    max_residual_m: float
    rms_residual_m: float
    span_fraction: float
    warnings: list[str] = field(default_factory=list)

    def values(self) -> dict[str, Any]:
        """The ``calibration`` fields the fit sets (the driver's parameter names)."""
        out: dict[str, Any] = {'model': self.model}
        if self.model == 'linear':
            out['gain_m_per_v'] = self.gain_m_per_v
            out['offset_v'] = self.offset_v
        out['polynomial_v_to_m'] = list(self.polynomial_v_to_m)
        return out

    def params(self, base: CalibrationParams | None = None) -> CalibrationParams:
        """The driver's calibration: ``base`` (its ``full_scale_v``, unused fields) with the
        fit's fields; ConfigError when the driver would refuse it (a polynomial that is not
        monotonic over the whole ADC range)."""
        return dataclasses.replace(base or CalibrationParams(), **self.values())

    def to_m(self, volts: float) -> float:
        """The fitted position (m) at ``volts``."""
        return float(np.polyval(np.asarray(self.polynomial_v_to_m), volts))


def _as_array(values: Sequence[float], name: str) -> NDArray[np.float64]:
    try:
        arr = np.asarray([float(v) for v in values], dtype=float)
    except (TypeError, ValueError):
        raise SampleError(f'{name}: expected numbers') from None
    bad = [i for i, v in enumerate(arr) if not math.isfinite(v)]
    if bad:
        raise SampleError(f'{name}: point {bad[0] + 1} is not finite ({arr[bad[0]]})')
    return arr


def _check_points(v: NDArray[np.float64], z: NDArray[np.float64], order: int) -> None:
    if v.size != z.size:
        raise SampleError(f'{v.size} voltages but {z.size} positions')
    if v.size < order + 2:
        raise SampleError(f'{v.size} points: an order {order} fit needs at least {order + 2} '
                          f'({order + 1} fix it, one more shows how well it fits)')
    zs = np.sort(z)
    close = np.flatnonzero(np.diff(zs) <= _SAME_POSITION_M)
    if close.size:
        raise SampleError(f'position {zs[close[0]]:.6g} m is measured twice: every point '
                          'needs its own position')
    by_volts = np.argsort(v, kind='stable')
    steps = np.diff(z[by_volts])
    if not (np.all(steps > 0.0) or np.all(steps < 0.0)):
        k = int(np.flatnonzero(np.sign(steps) != np.sign(steps[0]))[0])
        a, b = by_volts[k], by_volts[k + 1]
        raise SampleError(f'not monotonic: points {a + 1} ({v[a]:.6g} V, {z[a]:.6g} m) and '
                          f'{b + 1} ({v[b]:.6g} V, {z[b]:.6g} m) go the other way than the '
                          'rest (beyond the linear range, or a point mislabelled?)')


def _check_slope(coeffs: NDArray[np.float64], v_min: float, v_max: float) -> None:
    slope = np.polyder(coeffs)
    grid = np.polyval(slope, np.linspace(v_min, v_max, _SLOPE_GRID))
    roots = [r.real for r in np.roots(slope) if slope.size > 1
             and abs(r.imag) <= 1e-9 * max(1.0, abs(r.real)) and v_min <= r.real <= v_max]
    if roots or not (np.all(grid > 0.0) or np.all(grid < 0.0)):
        where = f' (its slope is zero at {roots[0]:.6g} V)' if roots else ''
        raise SampleError(f'the fit is not monotonic between {v_min:.6g} V and '
                          f'{v_max:.6g} V{where}: fewer terms, or more points')


def fit_calibration(volts: Sequence[float], positions_m: Sequence[float],
                    limits: FitLimits | None = None) -> CalibrationFit:
    """Least-squares calibration of one LVDT from measured points (module doc).

    ``volts[i]`` was read with the core at ``positions_m[i]``. Raises SampleError naming
    the failed check; a fit that passes may carry warnings (short span).
    """
    lim = limits or FitLimits()
    v = _as_array(volts, 'volts')
    z = _as_array(positions_m, 'positions')
    _check_points(v, z, lim.order)
    v_min, v_max = float(v.min()), float(v.max())
    if not v_max > v_min:
        raise SampleError(f'every point reads {v_min:.6g} V: the sensor does not respond')
    # Fitted on the volts mapped onto [-1, 1] (a well-conditioned least-squares problem at
    # any order), then converted to a polynomial in the volts themselves.
    scaled = np.polynomial.Polynomial.fit(v, z, lim.order, domain=[v_min, v_max])
    low_first = np.asarray(scaled.convert().coef, dtype=float)
    # convert() drops trailing zero terms (a line through the origin): pad them back.
    coeffs = np.concatenate([np.zeros(lim.order + 1 - low_first.size), low_first[::-1]])
    _check_slope(coeffs, v_min, v_max)
    residuals = np.polyval(coeffs, v) - z
    max_res = float(np.max(np.abs(residuals)))
    rms = float(np.sqrt(np.mean(residuals ** 2)))
    worst = int(np.argmax(np.abs(residuals)))
    if max_res > lim.max_residual_m:
        raise SampleError(f'largest residual {max_res * 1e3:.4g} mm (point {worst + 1}, '
                          f'{z[worst]:.6g} m) exceeds max_residual_m={lim.max_residual_m} m')
    if rms > lim.max_rms_m:
        raise SampleError(f'rms residual {rms * 1e3:.4g} mm exceeds max_rms_m='
                          f'{lim.max_rms_m} m')
    span = float(z.max() - z.min()) / (2.0 * lim.stroke_m)
    notes = []
    if span < lim.min_span_fraction:
        notes.append(f'the points span {float(z.max() - z.min()) * 1e3:.4g} mm, '
                     f'{span:.0%} of the stroke (+/-{lim.stroke_m} m): beyond '
                     f'{float(z.min()):.4g}..{float(z.max()):.4g} m the calibration is '
                     'extrapolated')
    if lim.order == 1:
        gain = float(coeffs[0])
        if gain == 0.0:
            raise SampleError('the fitted gain is 0 m/V: the sensor does not respond')
        offset = float(-coeffs[1] / gain)
        model = 'linear'
        coeff_list = [gain, -gain * offset]
    else:
        gain, offset = CalibrationParams().gain_m_per_v, CalibrationParams().offset_v
        model = 'polynomial'
        coeff_list = [float(c) for c in coeffs]
    return CalibrationFit(model=model, gain_m_per_v=gain, offset_v=offset,
                          polynomial_v_to_m=coeff_list, volts=[float(x) for x in v],
                          positions_m=[float(x) for x in z],
                          residuals_m=[float(r) for r in residuals], max_residual_m=max_res,
                          rms_residual_m=rms, span_fraction=span, warnings=notes)


def check_fit_for_driver(fit: CalibrationFit, base: CalibrationParams,
                         stroke_m: float) -> CalibrationParams:
    """The fit as the driver's calibration over ``base``; SampleError when the driver would
    refuse it: not monotonic on ``+/- full_scale_v``, or a position within the stroke that
    needs a voltage beyond the ADC's range."""
    try:
        params = fit.params(base)
        cal = Calibration(params)
        for z in (-stroke_m, stroke_m):
            cal.to_v(z)
    except (ConfigError, SampleError) as exc:
        raise SampleError(f'the driver would refuse this calibration: {exc}') from None
    return params
