"""Which FRF points a fit uses, and the fit of them: one rule for the sweep and the analysis.

A point is fitted when its segment is fitted (every kind but the probe's,
:func:`his_control.core.fvi.excitation.fitted`) and it passes the quality thresholds of
:class:`~his_control.core.tf_fit.FitParams`: coherence at least ``min_coherence`` and
signal-to-noise ``20 log10(|G| / u(G))`` at least ``min_snr_db``. The sweep's refinement
judges its passes with these functions and the node's report (``analysis.fvi_report``) fits
with them, so both see the same fit.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from his_control.core.errors import ModelError
from his_control.core.fvi.excitation import PROBE
from his_control.core.fvi.phasors import FrfPoint
from his_control.core.tf_fit import FitParams, FitResult, fit_tf


def fit_candidates(points: Sequence[FrfPoint]) -> list[FrfPoint]:
    """The points of fitted segments: all but the probe's (their ``kind``)."""
    return [p for p in points if p.kind != PROBE]


def below_thresholds(points: Sequence[FrfPoint],
                     params: FitParams) -> list[tuple[FrfPoint, str]]:
    """The points below the quality thresholds of ``params``, each with why.

    Coherence below ``min_coherence`` or signal-to-noise ``20 log10(|G| / u)`` below
    ``min_snr_db``; a point without a recorded coherence or uncertainty is judged on what it
    has.
    """
    out = []
    for p in points:
        why = []
        if math.isfinite(p.coherence) and p.coherence < params.min_coherence:
            why.append(f'coherence {p.coherence:.3f} < {params.min_coherence:g}')
        if math.isfinite(p.std) and p.std >= 0.0 and p.snr_db < params.min_snr_db:
            why.append(f'SNR {p.snr_db:.1f} dB < {params.min_snr_db:g} dB')
        if why:
            out.append((p, ', '.join(why)))
    return out


def passing(points: Sequence[FrfPoint], params: FitParams) -> list[FrfPoint]:
    """``points`` less those below the quality thresholds, in order."""
    bad = {id(p) for p, _ in below_thresholds(points, params)}
    return [p for p in points if id(p) not in bad]


def fit_frf(points: Sequence[FrfPoint], params: FitParams) -> FitResult:
    """Fit the points (SI) with ``params``; weights from their uncertainties when known."""
    omega = np.array([p.omega_rad_s for p in points])
    g = np.array([p.g for p in points])
    std = np.array([p.std for p in points])
    if params.weighting == 'uncertainty' and not (np.all(np.isfinite(std)) and
                                                  np.all(std > 0)):
        raise ModelError('weighting uncertainty: some points have no usable std (use '
                         'weighting relative)')
    return fit_tf(omega, g, std if params.weighting == 'uncertainty' else None, params)


def noise_per_sample(points: Sequence[FrfPoint]) -> float:
    """The roll noise (rad, 1 sigma per sample) the points' uncertainties imply; the median.

    For a line over whole periods of ``N`` uniform samples ``u(Y) = 2 s / sqrt(N)`` with ``s``
    the residual's standard deviation, so ``s = u(G) |U| sqrt(N) / 2`` (a measured moment's
    noise is in ``u(G)`` too: this is the output-referred equivalent). What is left in the
    residual besides noise (an unsettled transient, a nonlinearity) counts as noise here: the
    estimate errs on the large side. NaN when no point has an uncertainty.
    """
    s = [p.std * p.input_amplitude * math.sqrt(p.samples) / 2.0 for p in points
         if math.isfinite(p.std) and p.std >= 0.0 and p.samples > 0 and
         math.isfinite(p.input_amplitude)]
    return float(np.median(s)) if s else math.nan
