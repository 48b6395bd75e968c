"""Amplitude ranging: size a sweep from a short probe, for a rig nobody has identified.

The probe (:func:`~his_control.core.fvi.excitation.probe_plan`, segments of kind ``probe``)
measures a few lines at a small moment. Its points give

* a model: the sweep's fit orders fitted to the probe points that pass the quality
  thresholds, with the coefficients' covariance (:class:`PlantEstimate`); from it ``|G(f)|``
  and an upper bound ``|G| + 2 u(G)`` anywhere in the band
  (:func:`his_control.core.fvi.resonance.response_std`), and the slowest decay
  ``zeta w_n`` of its poles;
* the noise: the roll's per-sample standard deviation the points' uncertainties imply
  (:func:`his_control.core.fvi.quality.noise_per_sample`).

Each line of the sweep is then sized (:func:`line_amplitude`): the moment that gives
``target_roll_deg`` by the model, raised if needed so that the predicted SNR
``20 log10(A |G| sqrt(N) / (2 s))`` (``N`` samples, ``s`` the noise; what the point's
``snr_db`` will be) reaches ``min_snr_db``, and never above ``max_amplitude_nm`` nor above
the moment whose roll by the upper bound would pass ``(1 - limit_margin) roll_limit_deg``:
the limits win over the SNR, the SNR over the target. A line still short of the SNR at its
largest moment has its window lengthened (more whole periods, up to ``max_measure_s``).
The multisine keeps equal line amplitudes and its phases: its peak roll, the sum of the
lines through the model, is what is sized, and the SNR of its weakest line. Every segment
planned from the model settles at least ``settle_time_constants / (zeta w_n)``, the damping
taken 2 standard uncertainties low (at most halved): :meth:`PlantEstimate.decay_s_inv`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from his_control.core.errors import ModelError
from his_control.core.fvi.excitation import (Segment, line_periods, quantised_line,
                                             sine_segment, s_to_ns)
from his_control.core.fvi.params import FviParams, RangingParams
from his_control.core.fvi.phasors import FrfPoint
from his_control.core.fvi.quality import fit_frf, noise_per_sample, passing
from his_control.core.fvi.resonance import resonance, response_std
from his_control.core.tf_fit import FitResult

FloatArray = NDArray[np.float64]

#: The upper bound of the response the roll limit is checked with: |G| + COVERAGE u(G).
COVERAGE = 2.0


@dataclass(frozen=True)
class PlantEstimate:
    """What is known of the plant: a fit (SI, with its covariance) and the roll noise
    (rad, 1 sigma per sample)."""

    fit: FitResult
    noise_rad: float

    def magnitude(self, f_hz: FloatArray) -> FloatArray:
        """|G| of the fit at ``f_hz`` (rad per N·m)."""
        out: FloatArray = np.abs(self.fit.tf.freqresp(2.0 * np.pi * np.asarray(f_hz)))
        return out

    def upper(self, f_hz: FloatArray) -> FloatArray:
        """``|G| + 2 u(G)``: the response the roll limit is checked with."""
        std = response_std(self.fit, 2.0 * np.pi * np.asarray(f_hz, dtype=float))
        std = np.where(np.isfinite(std), std, 0.0)
        out: FloatArray = self.magnitude(f_hz) + COVERAGE * std
        return out

    def decay_s_inv(self) -> float:
        """The slowest decay rate the fit allows (1/s; NaN if unstable): ``min -Re p`` of its
        poles, the resonance's taken cautiously, ``w_n max(zeta - 2 u(zeta), zeta / 2)``: a
        probe of a few lines off a sharp resonance knows its damping poorly, and a settle
        too short leaves a transient the points' uncertainties do not show."""
        poles = self.fit.tf.poles()
        rates = [float(x) for x in -np.real(poles)]
        res = resonance(self.fit)
        if res is not None and math.isfinite(res.zeta_std):
            rates.append(res.wn_rad_s * max(res.zeta - COVERAGE * res.zeta_std, 0.5 * res.zeta))
        rate = min(rates) if rates else math.inf
        return rate if rate > 0.0 else math.nan


def estimate_plant(points: Sequence[FrfPoint], params: FviParams,
                   noise_rad: float | None = None) -> PlantEstimate:
    """Fit the points that pass the quality thresholds; ModelError (the reason) when they
    cannot size anything: too few good points, a fit that fails or is unstable.

    ``noise_rad``: the roll noise to keep (default: the points' own, :func:`noise_per_sample`).
    """
    good = passing(points, params.fit)
    over = params.fit.overparameterised(len(good))
    if not good or over:
        raise ModelError(f'{len(good)} of {len(points)} point(s) pass the quality thresholds '
                         f'(coherence >= {params.fit.min_coherence:g}, SNR >= '
                         f'{params.fit.min_snr_db:g} dB)' + (f': {over}' if over else ''))
    fit = fit_frf(good, params.fit)
    if not fit.tf.is_stable():
        raise ModelError('the fit is unstable')
    noise = noise_per_sample(good) if noise_rad is None else noise_rad
    if not (math.isfinite(noise) and noise >= 0.0):
        raise ModelError('the points give no noise estimate (no uncertainties)')
    return PlantEstimate(fit, noise)


def snr_db(amplitude_nm: float, g_abs: float, noise_rad: float, samples: int) -> float:
    """Predicted ``20 log10(|G| / u(G))`` of a line: ``u(G) = 2 s / (sqrt(N) A)``."""
    if noise_rad <= 0.0:
        return math.inf
    return 20.0 * math.log10(max(amplitude_nm * g_abs * math.sqrt(samples), 1e-300) /
                             (2.0 * noise_rad))


def line_amplitude(g_abs: float, g_upper: float, noise_rad: float, samples: int,
                   r: RangingParams, roll_limit_deg: float) -> tuple[float, str]:
    """The moment (N·m) of one line and what bounded it ('' when the target set it).

    Target roll ``/ |G|``, raised to reach ``min_snr_db``, then at most
    ``max_amplitude_nm`` and at most ``(1 - limit_margin) roll_limit / (|G| + 2 u)``.
    """
    safe = math.radians(roll_limit_deg) * (1.0 - r.limit_margin)
    a = math.radians(r.target_roll_deg) / g_abs
    why = ''
    if noise_rad > 0.0:
        need = 2.0 * noise_rad * 10.0 ** (r.min_snr_db / 20.0) / (g_abs * math.sqrt(samples))
        if need > a:
            a, why = need, 'min_snr_db'
    return _capped(a, why, r.max_amplitude_nm, safe / g_upper)


def _capped(a: float, why: str, by_max: float, by_limit: float) -> tuple[float, str]:
    """``a`` at most ``by_max`` (max_amplitude_nm) and ``by_limit`` (the roll limit)."""
    cap, cap_why = (by_max, 'max_amplitude_nm') if by_max <= by_limit else \
        (by_limit, 'roll_limit_deg')
    return (cap, cap_why) if a > cap else (a, why)


def settle_floor(params: FviParams, est: PlantEstimate) -> float:
    """The least settle (s) of a segment planned from ``est``: ``settle_min_s``, and
    ``settle_time_constants`` time constants of the slowest pole."""
    k = params.ranging.settle_time_constants
    rate = est.decay_s_inv()
    if k <= 0.0 or not math.isfinite(rate):
        return params.settle_min_s
    return max(params.settle_min_s, k / rate)


@dataclass(frozen=True)
class SizedLine:
    """A line as sized: frequency (Hz, quantised), periods and samples measured, moment
    (N·m), predicted roll (rad) and SNR (dB), and what bounded the moment ('' the target)."""

    f_hz: float
    periods: int
    samples: int
    amplitude_nm: float
    roll_rad: float
    snr_db: float
    limited_by: str


def _lengthened(r: RangingParams, snr: float, periods: int, f_base: float) -> int:
    """Whole periods for ``min_snr_db`` (SNR grows as sqrt(N)), within ``max_measure_s``."""
    if snr >= r.min_snr_db or not math.isfinite(snr):
        return periods
    want = math.ceil(periods * float(10.0 ** ((r.min_snr_db - snr) / 10.0)) - 1e-9)
    most = max(periods, int(math.floor(r.max_measure_s * f_base + 1e-9)))
    return min(want, most)


def size_line(params: FviParams, est: PlantEstimate, f_req: float,
              ranged: bool = True) -> SizedLine:
    """Size one stepped line near ``f_req`` from ``est`` (module doc).

    ``ranged=False`` (the refinement without ranging): ``amplitude_nm`` as configured, only
    lowered where the fit's upper bound would pass the roll limit with the margin.
    """
    r = params.ranging
    fs = params.sample_rate_hz
    periods = line_periods(params, f_req)
    f, samples = quantised_line(f_req, periods, fs)
    g, gu = float(est.magnitude(np.array([f]))[0]), float(est.upper(np.array([f]))[0])
    if ranged:
        a, why = line_amplitude(g, gu, est.noise_rad, samples, r, params.roll_limit_deg)
        more = _lengthened(r, snr_db(a, g, est.noise_rad, samples), periods, f)
        if more > periods:
            periods = more
            f, samples = quantised_line(f_req, periods, fs)
            why = why or 'min_snr_db'
    else:
        safe = math.radians(params.roll_limit_deg) * (1.0 - r.limit_margin)
        a, why = params.amplitude_nm, ''
        if a * gu > safe:
            a, why = safe / gu, 'roll_limit_deg'
    return SizedLine(f, periods, samples, a, a * g, snr_db(a, g, est.noise_rad, samples), why)


def ranged_stepped(params: FviParams, est: PlantEstimate, lines: Sequence[tuple[float, int,
                                                                                int]],
                   first_index: int, start_ns: int) -> tuple[tuple[Segment, ...],
                                                             list[SizedLine]]:
    """The stepped sweep's ``lines`` (frequency, periods, samples: ``stepped_lines``) sized
    from ``est``, placed from ``start_ns`` on, numbered from ``first_index``."""
    settle = settle_floor(params, est)
    segs: list[Segment] = []
    sized: list[SizedLine] = []
    used: set[int] = set()
    cursor = start_ns
    for f, _, _ in lines:
        line = size_line(params, est, f)
        key = round(line.f_hz * 1e9)
        if key in used:
            continue
        used.add(key)
        seg = sine_segment(params, first_index + len(segs), 'sine', line.f_hz, line.periods,
                           line.samples, line.amplitude_nm, cursor, settle)
        segs.append(seg)
        sized.append(line)
        cursor = seg.end_ns
    return tuple(segs), sized


def _multisine_peak(seg: Segment, gains: FloatArray, phases: FloatArray) -> float:
    """Peak over one base period of ``sum_k gains_k sin(w_k tau + phi_k + phases_k)``."""
    n0 = max(1, seg.samples // max(seg.periods, 1))
    tau = np.arange(n0 * 8) / (n0 * 8 * seg.base_hz)
    arg = 2.0 * np.pi * np.outer(tau, seg.lines_hz) + np.asarray(seg.phases_rad) + phases
    return float(np.max(np.abs(np.sin(arg) @ gains)))


def ranged_multisine(params: FviParams, est: PlantEstimate, template: Segment, index: int,
                     start_ns: int) -> tuple[Segment, list[SizedLine], float]:
    """The multisine ``template`` (its lines and phases) with its line amplitude, periods and
    settle from ``est``, placed at ``start_ns`` (module doc); its lines as sized (the moment:
    the segment's peak) and the peak roll predicted (rad)."""
    r = params.ranging
    lines = np.asarray(template.lines_hz)
    resp = est.fit.tf.freqresp(2.0 * np.pi * lines)
    g = np.abs(resp)
    gu = est.upper(lines)
    ones = np.ones(lines.size)
    # The moment's peak bounded between the grid's samples too (Segment.peak_bound_nm).
    n_grid = 8 * (template.samples // template.periods)
    x = math.pi * float(np.max(lines)) / (n_grid * template.base_hz)
    unit_moment = _multisine_peak(template, ones, np.zeros(lines.size)) / (1.0 - 0.5 * x * x)
    unit_roll = _multisine_peak(template, g, np.angle(resp))
    unit_upper = _multisine_peak(template, gu, np.angle(resp))
    n0 = template.samples // template.periods
    periods = template.periods
    safe = math.radians(params.roll_limit_deg) * (1.0 - r.limit_margin)
    a = math.radians(r.target_roll_deg) / unit_roll
    why = ''
    weakest = float(np.min(g))
    if est.noise_rad > 0.0:
        need = 2.0 * est.noise_rad * 10.0 ** (r.min_snr_db / 20.0) / (
            weakest * math.sqrt(periods * n0))
        if need > a:
            a, why = need, 'min_snr_db'
    a, why = _capped(a, why, r.max_amplitude_nm / unit_moment, safe / unit_upper)
    more = _lengthened(r, snr_db(a, weakest, est.noise_rad, periods * n0), periods,
                       template.base_hz)
    if more > periods:
        periods, why = more, why or 'min_snr_db'
    ramp = template.ramp_ns
    w0 = start_ns + ramp + s_to_ns(settle_floor(params, est))
    w1 = w0 + s_to_ns(periods * n0 / params.sample_rate_hz)
    seg = Segment(index, 'multisine', template.lines_hz, tuple(a for _ in lines),
                  template.phases_rad, template.base_hz, periods, periods * n0, start_ns,
                  ramp, w0, w1, w1 + ramp)
    sized = [SizedLine(float(f), periods, periods * n0, a * unit_moment, a * float(gk),
                       snr_db(a, float(gk), est.noise_rad, periods * n0), why)
             for f, gk in zip(lines, g)]
    return seg, sized, a * unit_roll
