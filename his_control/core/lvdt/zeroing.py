"""Zeroing one LVDT: the window of recent sane readings and the calibration that reads 0
at their mean (the driver's ``~/zero`` service).

:class:`ZeroWindow` holds the last ``size`` published displacements; any other reading (a
fault, a withheld one) or a parameter change empties it, so a full window is ``size``
consecutive sane readings under the calibration in force. :func:`zero_changes` gives the
parameter changes that make their mean read 0: a linear calibration moves ``offset_v`` by
``mean / gain_m_per_v``, a polynomial its constant term by ``-mean``.
"""
from __future__ import annotations

from collections import deque
from typing import Any

from his_control.core.errors import SampleError
from his_control.core.lvdt.calibration import CalibrationParams


class ZeroWindow:
    """The last ``size`` consecutive sane displacements (m)."""

    def __init__(self, size: int) -> None:
        self.size = int(size)
        self._z: deque[float] = deque(maxlen=self.size)

    def __len__(self) -> int:
        return len(self._z)

    def add(self, z_m: float) -> None:
        """One published displacement."""
        self._z.append(float(z_m))

    def clear(self, size: int | None = None) -> None:
        """Forget every reading (a fault, a new calibration); optionally a new size."""
        if size is not None and size != self.size:
            self.size = int(size)
            self._z = deque(maxlen=self.size)
        self._z.clear()

    def steady_mean(self, max_spread_m: float, rate_hz: float) -> tuple[float, float]:
        """Mean and spread (max - min, m) of a full window; SampleError when not full (with
        how long to wait at ``rate_hz``) or spread more than ``max_spread_m``."""
        n = len(self._z)
        if n < self.size:
            wait = (self.size - n) / rate_hz
            raise SampleError(f'only {n} of {self.size} sane readings since the last fault or '
                              f'parameter change: call again in {wait:.2g} s')
        spread = max(self._z) - min(self._z)
        if spread > max_spread_m:
            raise SampleError(f'not steady: the last {n} readings spread '
                              f'{spread * 1e3:.4g} mm, more than zero_max_spread_m='
                              f'{max_spread_m} m')
        return sum(self._z) / n, spread


def zero_changes(cal: CalibrationParams, mean_m: float) -> dict[str, Any]:
    """The ``calibration.*`` parameter changes after which ``mean_m`` reads 0."""
    if cal.model == 'linear':
        return {'calibration.offset_v': cal.offset_v + mean_m / cal.gain_m_per_v}
    coeffs = list(cal.polynomial_v_to_m)
    coeffs[-1] -= mean_m
    return {'calibration.polynomial_v_to_m': coeffs}
