"""Refinement: extra lines around the resonance until its frequency and damping are known.

After the sweep (and after each extra pass) the fitted points give a fit with its
coefficient covariance and the resonance with its uncertainties
(:func:`his_control.core.fvi.resonance.resonance`). It is known when both expanded
uncertainties (``COVERAGE`` = 2 standard uncertainties, about 95 %) are within
``wn_tolerance_pct`` and ``damping_tolerance_pct``; otherwise, up to ``max_passes`` times,
``lines_per_pass`` stepped lines are added (segments of kind ``refine``).

Where: candidates are the quantised lines (whole periods in whole samples) evenly spread
over ``f_n +/- span_bandwidths * max(zeta f_n, 2 u(f_n))`` within the band, less those
already fitted (a fit refuses two points at one frequency). The lines are picked one at a
time where the fit is least sure of the resonance: the candidate whose point, measured with
the uncertainty its size predicts (``u = 2 s / (sqrt(N) A)``, ``s`` the roll noise), most
reduces ``(u(w_n) / t_wn)^2 + (u(zeta) / t_zeta)^2`` (``t``: the standard uncertainties the
tolerances allow). The covariance after a point is the Kalman update
``C - C R^T (R C R^T + u^2/2 I)^-1 R C`` with ``R`` the real and imaginary rows of
``dG/dtheta`` there, and the next pick starts from it, so the lines of a pass spread where
each adds most. (Picking where the response's own uncertainty ``u(G) / |G|`` is largest
went, for a heavily damped plant, to the top of the band, where the zero is least known
and the resonance gains nothing.)
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from his_control.core.fvi.excitation import line_periods, quantised_line
from his_control.core.fvi.params import FviParams, RefineParams
from his_control.core.fvi.resonance import Resonance, resonance_parts, response_gradient
from his_control.core.tf_fit import FitResult

FloatArray = NDArray[np.float64]

#: Expanded uncertainty = COVERAGE x the standard uncertainty, compared with the tolerances.
COVERAGE = 2.0
#: Candidate lines spread over the resonance band.
CANDIDATES = 41


def within_tolerance(res: Resonance, refine: RefineParams) -> bool:
    """Both expanded uncertainties within their tolerance (NaN: not known, so not within)."""
    return bool(COVERAGE * res.wn_rel <= refine.wn_tolerance_pct / 100.0 and
                COVERAGE * res.zeta_rel <= refine.damping_tolerance_pct / 100.0)


def describe(res: Resonance) -> str:
    """``f_n 2.1156 Hz +/- 0.012 %, zeta 0.05820 +/- 0.41 %`` (expanded uncertainties)."""
    return (f'f_n {res.f_hz:.5g} Hz +/- {100 * COVERAGE * res.wn_rel:.2g} %, zeta '
            f'{res.zeta:.4g} +/- {100 * COVERAGE * res.zeta_rel:.2g} % (2 u)')


def candidate_lines(params: FviParams, res: Resonance,
                    taken_hz: Sequence[float]) -> list[tuple[float, int, int]]:
    """The quantised lines (frequency, periods, samples) the pass may pick (module doc)."""
    half = params.refine.span_bandwidths * max(abs(res.zeta) * res.f_hz, 2.0 * res.f_std_hz)
    lo = max(res.f_hz - half, params.f_min_hz)
    hi = min(res.f_hz + half, params.f_max_hz)
    if not hi > lo:
        return []
    taken = np.asarray(sorted(taken_hz), dtype=float)
    out: list[tuple[float, int, int]] = []
    seen: set[int] = set()
    for f_req in np.linspace(lo, hi, CANDIDATES):
        periods = line_periods(params, float(f_req))
        f, samples = quantised_line(float(f_req), periods, params.sample_rate_hz)
        key = round(f * 1e9)
        if key in seen or (taken.size and np.min(np.abs(taken - f)) <= 1e-9 * f):
            continue
        seen.add(key)
        out.append((f, periods, samples))
    return out


def pick_lines(fit: FitResult, f_hz: Sequence[float], predicted_std: Sequence[float],
               count: int, refine: RefineParams) -> list[int]:
    """Indices of ``count`` of the candidate lines ``f_hz``, picked one at a time where a
    point most reduces what is not known of the resonance (module doc); ``predicted_std``:
    the standard uncertainty (complex rms) a point measured at each would have."""
    parts = resonance_parts(fit)
    cov = np.array(fit.cov, dtype=float)
    if not len(f_hz) or parts is None or not np.all(np.isfinite(cov)):
        return list(range(min(count, len(f_hz))))
    wn, zeta, g_wn, g_zeta = parts
    # The standard uncertainties the tolerances allow (they are expanded, COVERAGE u).
    t_wn = wn * refine.wn_tolerance_pct / 100.0 / COVERAGE
    t_zeta = abs(zeta) * refine.damping_tolerance_pct / 100.0 / COVERAGE
    f = np.asarray(f_hz, dtype=float)
    grad = response_gradient(fit, 2.0 * np.pi * f)
    mag = np.abs(fit.tf.freqresp(2.0 * np.pi * f))

    def updated(c: FloatArray, k: int) -> FloatArray:
        rows = np.vstack([grad[k].real, grad[k].imag])
        u = max(float(predicted_std[k]), 1e-12 * float(mag[k]))
        s = rows @ c @ rows.T + 0.5 * u * u * np.eye(2)
        out: FloatArray = c - c @ rows.T @ np.linalg.solve(s, rows @ c)
        return 0.5 * (out + out.T)

    def unknown(c: FloatArray) -> float:
        return float(g_wn @ c @ g_wn) / t_wn ** 2 + float(g_zeta @ c @ g_zeta) / t_zeta ** 2

    chosen: list[int] = []
    for _ in range(min(count, f.size)):
        left = [(unknown(updated(cov, k)), k) for k in range(f.size) if k not in chosen]
        _, best = min(left)
        chosen.append(best)
        cov = updated(cov, best)
    return chosen


def predicted_point_std(amplitude_nm: float, noise_rad: float, samples: int) -> float:
    """Standard uncertainty of a point measured at ``amplitude_nm`` over ``samples``:
    ``2 s / (sqrt(N) A)``."""
    return 2.0 * noise_rad / (math.sqrt(samples) * amplitude_nm)
