"""One LVDT's calibration, volts <-> metres: :class:`CalibrationParams` says how (linear or
a polynomial that is monotonic over the ADC's range), :class:`Calibration` converts.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from his_control.core.errors import ConfigError, SampleError
from his_control.core.params import Params, param

CALIBRATION_MODELS = ('linear', 'polynomial')

#: Highest polynomial degree accepted: a calibration needs a few terms, more is over-fitting.
MAX_POLYNOMIAL_DEGREE = 7
#: Points on which a polynomial's slope is checked for monotonicity (besides its zeros).
_SLOPE_GRID = 2001


@dataclass(frozen=True)
class CalibrationParams(Params):
    """Volts -> metres: linear ``z = gain (v - offset)`` or a polynomial in ``v``.

    A polynomial is ``z = c[0] v^n + ... + c[n-1] v + c[n]`` (m, v in volts, coefficients
    highest power first, ``numpy.polyval`` order). It must be strictly monotonic on
    ``+/- full_scale_v``, so that every displacement has exactly one voltage.
    """

    model: str = param('linear', 'linear: gain_m_per_v and offset_v; polynomial: '
                       'polynomial_v_to_m', choices=CALIBRATION_MODELS)
    gain_m_per_v: float = param(0.01, 'linear: displacement per volt (1 / sensitivity; '
                                'negative for a sensor mounted upside down)', lo=-1e3, hi=1e3)
    offset_v: float = param(0.0, 'linear: sensor output at zero displacement',
                            lo=-100.0, hi=100.0)
    polynomial_v_to_m: list[float] = param(
        [0.01, 0.0], 'polynomial: coefficients volts -> metres, highest power first '
        '(used when model is polynomial)')
    full_scale_v: float = param(10.5, 'ADC input range +/-: readings beyond are out of stroke; '
                                'a polynomial must be monotonic inside it',
                                lo=0.0, lo_open=True, hi=1000.0)

    def check(self) -> None:
        if self.model == 'linear' and self.gain_m_per_v == 0.0:
            raise ConfigError('gain_m_per_v=0.0: a linear calibration needs a non-zero gain')
        if self.model == 'polynomial':
            _check_polynomial(self.polynomial_v_to_m, self.full_scale_v)


def _check_polynomial(coeffs: Sequence[float], full_scale_v: float) -> None:
    """Refuse a polynomial that is not strictly monotonic on ``+/- full_scale_v``."""
    if not 2 <= len(coeffs) <= MAX_POLYNOMIAL_DEGREE + 1:
        raise ConfigError(f'polynomial_v_to_m={list(coeffs)}: needs 2 to '
                          f'{MAX_POLYNOMIAL_DEGREE + 1} coefficients (degree 1 to '
                          f'{MAX_POLYNOMIAL_DEGREE}), highest power first')
    slope = np.polyder(np.asarray(coeffs, dtype=float))
    if not np.any(slope):
        raise ConfigError(f'polynomial_v_to_m={list(coeffs)}: constant, it cannot calibrate')
    if slope.size > 1:
        for root in np.roots(slope):
            if abs(root.imag) <= 1e-9 * max(1.0, abs(root.real)) and \
                    abs(root.real) <= full_scale_v:
                raise ConfigError(
                    f'polynomial_v_to_m={list(coeffs)}: not monotonic, its slope is zero at '
                    f'{root.real:.6g} V inside +/-full_scale_v={full_scale_v} V')
    # The roots catch every sign change; the grid guards against ill-conditioned roots.
    grid = np.polyval(slope, np.linspace(-full_scale_v, full_scale_v, _SLOPE_GRID))
    if not (np.all(grid > 0.0) or np.all(grid < 0.0)):
        raise ConfigError(f'polynomial_v_to_m={list(coeffs)}: not monotonic on '
                          f'+/-full_scale_v={full_scale_v} V')


class Calibration:
    """Volts <-> metres for one sensor (see :class:`CalibrationParams`)."""

    def __init__(self, params: CalibrationParams) -> None:
        self.params = params
        self._poly: NDArray[np.float64] | None = None
        if params.model == 'polynomial':
            self._poly = np.asarray(params.polynomial_v_to_m, dtype=float)

    def to_m(self, volts: float) -> float:
        """Displacement (m) for a sensor voltage (V)."""
        p = self.params
        if self._poly is None:
            return p.gain_m_per_v * (volts - p.offset_v)
        return float(np.polyval(self._poly, volts))

    def to_v(self, z_m: float) -> float:
        """Sensor voltage (V) for a displacement (m); SampleError outside the ADC range.

        The polynomial is inverted by its real root inside ``+/- full_scale_v`` (there is at
        most one: it is monotonic there), polished with a Newton step.
        """
        p = self.params
        fs = p.full_scale_v
        if self._poly is None:
            v = z_m / p.gain_m_per_v + p.offset_v
        else:
            shifted = self._poly.copy()
            shifted[-1] -= z_m
            tol = 1e-9 * fs
            real = [r.real for r in np.roots(shifted)
                    if abs(r.imag) <= 1e-7 * max(1.0, abs(r.real)) and abs(r.real) <= fs + tol]
            if not real:
                raise SampleError(f'{z_m} m: no voltage within +/-{fs} V reads this')
            v = min(real, key=lambda r: abs(np.polyval(shifted, r)))
            slope = float(np.polyval(np.polyder(self._poly), v))
            v -= float(np.polyval(shifted, v)) / slope
        if not abs(v) <= fs * (1.0 + 1e-9):
            raise SampleError(f'{z_m} m: needs {v:.6g} V, beyond +/-{fs} V')
        return float(v)
