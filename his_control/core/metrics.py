"""Response metrics: peak, settling time, final value (drop tests, step responses)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from his_control.core.errors import HisControlError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ResponseMetrics:
    """Peak |y| and when, the final value used, the 2 % settling time (None: not settled).

    ``band`` is the half-width of the settling band in the units of y; ``band_fraction`` that
    band as a fraction of the event size.
    """

    peak: float
    peak_time_s: float
    final: float
    settling_time_s: float | None
    band_fraction: float
    band: float


def settling_time(t_s: FloatArray, y: FloatArray, final: float, reference: float,
                  band_fraction: float = 0.02) -> float | None:
    """First time after which ``|y - final| <= band_fraction * |reference|`` for good.

    ``t_s`` is measured from the start of the event. None when the last sample is still
    outside the band (the record is too short to say).
    """
    t_s = np.asarray(t_s, dtype=float)
    y = np.asarray(y, dtype=float)
    if t_s.shape != y.shape or t_s.size == 0:
        raise HisControlError('settling_time: t and y must be non-empty and of equal length')
    band = band_fraction * abs(reference)
    outside = np.flatnonzero(np.abs(y - final) > band)
    if outside.size == 0:
        return float(t_s[0])
    last = int(outside[-1])
    if last == t_s.size - 1:
        return None
    return float(t_s[last + 1])


def response_metrics(t_s: FloatArray, y: FloatArray, final: float | None = None,
                     initial: float | None = None, band_fraction: float = 0.02,
                     tail_fraction: float = 0.1,
                     band_abs: float | None = None) -> ResponseMetrics:
    """Metrics of an event response that starts at ``t_s[0]``.

    The settling band is ``band_fraction`` of the size of the event, the larger of the
    change |initial - final| and the largest excursion max|y - final|: for a step from rest
    that is the usual 2 % of the final value; for a release from an angle, 2 % of the initial
    angle; for a controlled step that returns to zero, 2 % of its peak. ``band_abs`` gives the
    band's half-width directly (the same band for runs that are compared). ``final`` defaults
    to the mean of the last ``tail_fraction`` of the record, ``initial`` to the first sample.
    """
    t_s = np.asarray(t_s, dtype=float)
    y = np.asarray(y, dtype=float)
    if t_s.size < 2 or t_s.shape != y.shape:
        raise HisControlError('response_metrics: need two or more samples, t and y alike')
    if not np.all(np.isfinite(y)):
        raise HisControlError('response_metrics: the record holds non-finite values')
    if final is None:
        n_tail = max(1, int(round(tail_fraction * y.size)))
        final = float(np.mean(y[-n_tail:]))
    if initial is None:
        initial = float(y[0])
    k = int(np.argmax(np.abs(y)))
    t_rel = t_s - t_s[0]
    size = max(abs(initial - final), float(np.max(np.abs(y - final))))
    if band_abs is not None:
        band = band_abs
        band_fraction = band_abs / size if size > 0.0 else math.inf
    else:
        band = band_fraction * size
    settle = settling_time(t_rel, y, final, band, 1.0)
    return ResponseMetrics(float(abs(y[k])), float(t_rel[k]), float(final), settle,
                           band_fraction, band)
