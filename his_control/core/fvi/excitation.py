"""Excitation design: whole periods in whole samples, so every excited line is an exact FFT line.

Both excitations make the measured window hold whole periods of every excited line in a whole
number of samples at the measurement rate ``fs`` (no leakage):

* ``stepped``: one sine per segment at ``f = M fs / N``: ``M`` whole periods in ``N`` whole
  samples, ``N = round(M fs / f_requested)`` (the frequency moves by at most ``f / 2N``);
* ``multisine``: one periodic segment with lines at harmonics ``h_k f0``, ``f0 = fs / N0``
  (``N0`` samples a period), equal amplitudes, Schroeder phases refined by clipping (a low
  crest factor ``max|u| / rms(u)``), measured over ``M`` whole periods.

Each segment: raised-cosine ramp in, settle (the transient dies), the window of ``M`` whole
periods, ramp out. The moment (N·m) is ``u(t) = e(t) sum_k a_k sin(w_k (t - t_w) + phi_k)``
with ``t_w`` the window start and ``e`` the envelope (0 -> 1 -> 0).

A segment's ``kind`` says what it is for (:data:`SEGMENT_KINDS`): ``sine`` and ``multisine``
(the sweep), ``probe`` (amplitude ranging's short probe before the sweep, never fitted) and
``refine`` (a line added around the resonance after the first pass). Which points enter the
fit is decided by the kind alone (:func:`fitted`): every segment's but the probe's.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from his_control.core.errors import ConfigError
from his_control.core.fvi.params import FviParams
from his_control.core.units import NS

FloatArray = NDArray[np.float64]

#: The probe of amplitude ranging: measured, reported, never fitted.
PROBE = 'probe'
#: A line added by the refinement around the resonance (fitted with the sweep's).
REFINE = 'refine'
#: Every kind a segment can be: the sweep's two, the probe, the refinement's lines.
SEGMENT_KINDS = ('sine', 'multisine', PROBE, REFINE)


@dataclass(frozen=True)
class Segment:
    """One excitation segment; times are ns from the start of the plan.

    ``lines_hz`` (K,), ``amplitudes_nm`` (K,), ``phases_rad`` (K,); ``periods`` whole periods of
    the base frequency ``base_hz`` (stepped: the sine's own) fill the window
    ``[window_start_ns, window_end_ns)``, ``samples`` samples at the measurement rate.
    """

    index: int
    kind: str
    lines_hz: tuple[float, ...]
    amplitudes_nm: tuple[float, ...]
    phases_rad: tuple[float, ...]
    base_hz: float
    periods: int
    samples: int
    start_ns: int
    ramp_ns: int
    window_start_ns: int
    window_end_ns: int
    end_ns: int

    def envelope(self, t_ns: int) -> float:
        """Raised-cosine ramp in over ``ramp_ns`` from ``start_ns``, ramp out to ``end_ns``."""
        if t_ns < self.start_ns or t_ns >= self.end_ns:
            return 0.0
        if self.ramp_ns <= 0:
            return 1.0
        up = (t_ns - self.start_ns) / self.ramp_ns
        down = (self.end_ns - t_ns) / self.ramp_ns
        x = min(up, down, 1.0)
        return 0.5 * (1.0 - math.cos(math.pi * x))

    def moment(self, t_ns: int) -> float:
        """The roll moment (N·m) at ``t_ns`` (ns from the plan start)."""
        env = self.envelope(t_ns)
        if env == 0.0:
            return 0.0
        tau = (t_ns - self.window_start_ns) / NS
        total = 0.0
        for f, a, p in zip(self.lines_hz, self.amplitudes_nm, self.phases_rad):
            total += a * math.sin(2.0 * math.pi * f * tau + p)
        return env * total

    @property
    def duration_s(self) -> float:
        """Rig time the segment takes (s)."""
        return (self.end_ns - self.start_ns) / NS

    def peak_nm(self) -> float:
        """Largest |u| of the segment (N·m; sampled finely over one base period)."""
        n = max(64, 8 * self.samples // max(self.periods, 1))
        tau = np.arange(n) / (n * self.base_hz)
        u = sum(a * np.sin(2 * np.pi * f * tau + p) for f, a, p in
                zip(self.lines_hz, self.amplitudes_nm, self.phases_rad))
        return float(np.max(np.abs(u)))

    def peak_bound_nm(self) -> float:
        """An upper bound of |u| anywhere, not only on :meth:`peak_nm`'s grid (spacing ``h``):
        a sum of sines up to ``f`` has ``|u''| <= (2 pi f)^2 max|u|`` (Bernstein), so the
        peak exceeds the nearest grid value by at most ``(pi f h)^2 / 2`` of itself."""
        if len(self.lines_hz) == 1:
            return abs(self.amplitudes_nm[0])
        n = max(64, 8 * self.samples // max(self.periods, 1))
        x = math.pi * max(self.lines_hz) / (n * self.base_hz)
        return self.peak_nm() / (1.0 - 0.5 * x * x)


def fitted(seg: Segment) -> bool:
    """True when the points of ``seg`` enter the fit: every kind but the probe's (its lines
    were measured at another, smaller amplitude, to size the sweep)."""
    return seg.kind != PROBE


@dataclass(frozen=True)
class ExcitationPlan:
    """The whole excitation: segments back to back from t = 0 (ns)."""

    kind: str
    segments: tuple[Segment, ...]
    sample_rate_hz: float

    @property
    def duration_ns(self) -> int:
        """End of the last segment (ns)."""
        return self.segments[-1].end_ns if self.segments else 0

    @property
    def lines_hz(self) -> FloatArray:
        """Every excited frequency, in order, shape (K,)."""
        return np.array([f for s in self.segments for f in s.lines_hz])

    def peak_moment_nm(self) -> float:
        """Largest |u| of any segment (sampled finely over one window)."""
        return max((seg.peak_nm() for seg in self.segments), default=0.0)


def s_to_ns(t_s: float) -> int:
    """Seconds to whole nanoseconds (rounded)."""
    return int(round(t_s * NS))


def quantised_line(f_req: float, periods: int, fs: float) -> tuple[float, int]:
    """The frequency nearest ``f_req`` with ``periods`` whole periods in whole samples at
    ``fs``, and those samples: ``N = round(M fs / f_req)``, ``f = M fs / N``."""
    samples = int(round(periods * fs / f_req))
    return periods * fs / samples, samples


def line_periods(params: FviParams, f_req: float) -> int:
    """Whole periods a stepped line at ``f_req`` is measured over: ``measure_periods``, and
    enough for ``measure_min_s``."""
    return max(params.measure_periods, math.ceil(params.measure_min_s * f_req - 1e-9))


def sine_segment(params: FviParams, index: int, kind: str, f: float, periods: int,
                 samples: int, amplitude_nm: float, start_ns: int,
                 settle_min_s: float | None = None) -> Segment:
    """One sine of ``periods`` periods in ``samples`` samples (``f`` quantised) from
    ``start_ns``: ramp in, settle (``settle_periods``, and ``settle_min_s``: the parameter's
    unless given), the window, ramp out (module doc)."""
    floor = params.settle_min_s if settle_min_s is None else settle_min_s
    ramp = s_to_ns(min(params.ramp_periods / f, params.ramp_max_s))
    settle = s_to_ns(max(params.settle_periods / f, floor))
    w0 = start_ns + ramp + settle
    w1 = w0 + s_to_ns(samples / params.sample_rate_hz)
    return Segment(index, kind, (float(f),), (float(amplitude_nm),), (0.0,), float(f),
                   periods, samples, start_ns, ramp, w0, w1, w1 + ramp)


def stepped_lines(params: FviParams) -> list[tuple[float, int, int]]:
    """The stepped sweep's lines: (frequency, periods, samples) of each log-spaced
    frequency moved to ``f = M fs / N``; a request that falls on a line already taken is
    dropped."""
    out: list[tuple[float, int, int]] = []
    used: set[int] = set()
    for f_req in np.geomspace(params.f_min_hz, params.f_max_hz, params.count):
        periods = line_periods(params, float(f_req))
        f, samples = quantised_line(float(f_req), periods, params.sample_rate_hz)
        key = round(f * 1e9)
        if key in used:
            continue  # two requests fell on the same quantised frequency
        used.add(key)
        out.append((f, periods, samples))
    return out


def stepped_plan(params: FviParams) -> ExcitationPlan:
    """One segment per log-spaced frequency, each moved to ``f = M fs / N`` (module doc)."""
    segments: list[Segment] = []
    cursor = 0
    for f, periods, samples in stepped_lines(params):
        seg = sine_segment(params, len(segments), 'sine', f, periods, samples,
                           params.amplitude_nm, cursor)
        segments.append(seg)
        cursor = seg.end_ns
    return ExcitationPlan('stepped', tuple(segments), params.sample_rate_hz)


def shifted(seg: Segment, index: int, offset_ns: int, kind: str | None = None) -> Segment:
    """``seg`` renumbered ``index``, every time ``offset_ns`` later, optionally another
    kind: a stage's segments placed after those already in a plan."""
    return Segment(index, seg.kind if kind is None else kind, seg.lines_hz, seg.amplitudes_nm,
                   seg.phases_rad, seg.base_hz, seg.periods, seg.samples,
                   seg.start_ns + offset_ns, seg.ramp_ns, seg.window_start_ns + offset_ns,
                   seg.window_end_ns + offset_ns, seg.end_ns + offset_ns)


def scaled(seg: Segment, factor: float) -> Segment:
    """``seg`` with every line's amplitude times ``factor``."""
    return dataclasses.replace(seg, amplitudes_nm=tuple(a * factor for a in seg.amplitudes_nm))


def resettled(params: FviParams, seg: Segment, settle_min_s: float) -> Segment:
    """``seg`` settled at least ``settle_min_s`` (a sine also ``settle_periods``) after its
    ramp in; the window as long, the ramp out after it."""
    settle = settle_min_s if len(seg.lines_hz) > 1 else \
        max(params.settle_periods / seg.base_hz, settle_min_s)
    w0 = seg.start_ns + seg.ramp_ns + s_to_ns(settle)
    w1 = w0 + seg.window_end_ns - seg.window_start_ns
    return dataclasses.replace(seg, window_start_ns=w0, window_end_ns=w1,
                               end_ns=w1 + seg.end_ns - seg.window_end_ns)


def extended(plan: ExcitationPlan, segments: tuple[Segment, ...]) -> ExcitationPlan:
    """A new plan: ``plan``'s segments, then ``segments`` (already placed and numbered)."""
    return ExcitationPlan(plan.kind, plan.segments + segments, plan.sample_rate_hz)


def log_harmonics(h_max: int, count: int) -> list[int]:
    """``count`` distinct harmonic numbers from 1 to ``h_max``, as log-spaced as integers go."""
    if count > h_max:
        raise ConfigError(f'{count} lines do not fit between the base frequency and f_max '
                          f'({h_max} harmonics): lower count or f_min_hz')
    if count == 1:
        return [1]
    out: list[int] = []
    for i, x in enumerate(np.geomspace(1.0, h_max, count)):
        h = max(int(round(x)), out[-1] + 1 if out else 1)
        h = min(h, h_max - (count - 1 - i))  # leave room for the lines still to place
        out.append(h)
    return out


def multisine_phases(harmonics: list[int], n_samples: int,
                     iterations: int = 300) -> tuple[FloatArray, float]:
    """Phases (K,) of equal-amplitude lines with a low crest factor, and that crest factor.

    Start from Schroeder's ``phi_k = -pi k (k - 1) / K`` (k = 1..K, the lines in order), then
    alternate clipping the peaks in time and restoring the line amplitudes in frequency
    (van der Ouderaa et al., 1988), keeping the best crest factor seen.
    """
    h = np.asarray(harmonics)
    k = np.arange(1, h.size + 1)
    phases = -np.pi * k * (k - 1) / h.size
    theta = 2.0 * np.pi * np.outer(np.arange(n_samples) / n_samples, h)

    def crest(p: FloatArray) -> tuple[float, FloatArray]:
        x = np.sin(theta + p).sum(axis=1)
        return float(np.max(np.abs(x)) / np.sqrt(np.mean(x ** 2))), x

    best_cf, x = crest(phases)
    best = phases.copy()
    for _ in range(iterations):
        # Clipping hard (70 % of the peak) converges faster than gently, to the same level.
        peak = np.max(np.abs(x))
        clipped = np.clip(x, -0.7 * peak, 0.7 * peak)
        spectrum = np.fft.rfft(clipped)
        # x = sum sin(theta + p) has bin h equal to (N/2) e^{j (p - pi/2)}.
        phases = np.angle(spectrum[h]) + 0.5 * np.pi
        cf, x = crest(phases)
        if cf < best_cf:
            best_cf, best = cf, phases.copy()
    return np.mod(best + np.pi, 2.0 * np.pi) - np.pi, best_cf


def multisine_lines(params: FviParams) -> tuple[int, float, list[int]]:
    """Samples per base period ``n0``, base frequency ``f0`` (Hz) and the harmonic numbers
    of a multisine (cheap: what :func:`multisine_plan` refuses, without the phases)."""
    n0 = int(round(params.sample_rate_hz / params.f_min_hz))
    f0 = params.sample_rate_hz / n0
    h_max = int(math.floor(params.f_max_hz / f0 + 1e-9))
    return n0, f0, log_harmonics(h_max, params.count)


def check_plan(params: FviParams) -> None:
    """ConfigError when no excitation plan fits ``params`` (fast: no phase optimisation);
    with ranging, the probe's too."""
    for p in (params, probe_params(params)) if params.ranging.enabled else (params,):
        if p.excitation == 'multisine':
            multisine_lines(p)
        else:
            stepped_plan(p)


def multisine_plan(params: FviParams) -> ExcitationPlan:
    """One periodic segment: ``count`` log-spaced harmonics of ``f0 ~ f_min`` up to ``f_max``."""
    fs = params.sample_rate_hz
    n0, f0, harmonics = multisine_lines(params)
    phases, _ = multisine_phases(harmonics, max(n0, 16 * harmonics[-1]))
    tau = np.arange(n0 * 8) / (n0 * 8 * f0)
    unit = np.sin(2 * np.pi * f0 * np.outer(tau, harmonics) + phases).sum(axis=1)
    a = params.amplitude_nm / float(np.max(np.abs(unit)))
    periods = max(params.measure_periods, math.ceil(params.measure_min_s * f0 - 1e-9))
    ramp = s_to_ns(min(params.ramp_periods / f0, params.ramp_max_s))
    settle = s_to_ns(params.settle_min_s)
    window = s_to_ns(periods * n0 / fs)
    w0 = ramp + settle
    seg = Segment(0, 'multisine', tuple(float(h * f0) for h in harmonics),
                  tuple(a for _ in harmonics), tuple(float(p) for p in phases), float(f0),
                  periods, periods * n0, 0, ramp, w0, w0 + window, w0 + window + ramp)
    return ExcitationPlan('multisine', (seg,), fs)


def build_plan(params: FviParams) -> ExcitationPlan:
    """The excitation ``params.excitation`` asks for."""
    if params.excitation == 'multisine':
        return multisine_plan(params)
    return stepped_plan(params)


def probe_params(params: FviParams) -> FviParams:
    """What amplitude ranging's probe runs with: the sweep's excitation, band and timing,
    ``ranging.probe_count`` lines at ``ranging.probe_amplitude_nm`` measured over
    ``ranging.probe_periods`` periods."""
    r = params.ranging
    return dataclasses.replace(params, count=r.probe_count, amplitude_nm=r.probe_amplitude_nm,
                               measure_periods=r.probe_periods)


def probe_plan(params: FviParams) -> ExcitationPlan:
    """The probe (:func:`probe_params`), every segment of kind ``probe``."""
    plan = build_plan(probe_params(params))
    return ExcitationPlan(plan.kind, tuple(shifted(s, s.index, 0, PROBE)
                                           for s in plan.segments), plan.sample_rate_hz)


#: The fields of a segment in :func:`plan_to_json`, in order.
_SEGMENT_FIELDS = ('index', 'kind', 'lines_hz', 'amplitudes_nm', 'phases_rad', 'base_hz',
                   'periods', 'samples', 'start_ns', 'ramp_ns', 'window_start_ns',
                   'window_end_ns', 'end_ns')


def plan_to_json(plan: ExcitationPlan) -> str:
    """The plan as compact JSON (floats round-trip exactly): what a sweep ran, for a recorder."""
    return json.dumps({'kind': plan.kind, 'sample_rate_hz': plan.sample_rate_hz,
                       'segments': [[getattr(s, k) for k in _SEGMENT_FIELDS]
                                    for s in plan.segments]}, separators=(',', ':'))


def plan_from_json(text: str) -> ExcitationPlan:
    """The plan :func:`plan_to_json` wrote; ConfigError, with the reason, for anything else."""
    try:
        d = json.loads(text)
        segments = []
        for row in d['segments']:
            if len(row) != len(_SEGMENT_FIELDS):
                raise ValueError(f'a segment has {len(row)} fields, not '
                                 f'{len(_SEGMENT_FIELDS)}')
            f = dict(zip(_SEGMENT_FIELDS, row))
            lines = tuple(float(x) for x in f['lines_hz'])
            amps = tuple(float(x) for x in f['amplitudes_nm'])
            phases = tuple(float(x) for x in f['phases_rad'])
            times = [int(f[k]) for k in ('start_ns', 'ramp_ns', 'window_start_ns',
                                         'window_end_ns', 'end_ns')]
            if not (len(lines) == len(amps) == len(phases) > 0) or not all(
                    math.isfinite(x) for x in lines + amps + phases):
                raise ValueError('a segment\'s lines, amplitudes and phases do not match')
            start, ramp, w0, w1, end = times
            if not (0 <= start <= w0 < w1 <= end and ramp >= 0):
                raise ValueError(f'segment {f["index"]}: its times are out of order')
            if f['kind'] not in SEGMENT_KINDS:
                raise ValueError(f'segment {f["index"]}: kind {f["kind"]!r} is none of '
                                 f'{", ".join(SEGMENT_KINDS)}')
            segments.append(Segment(int(f['index']), str(f['kind']), lines, amps, phases,
                                    float(f['base_hz']), int(f['periods']),
                                    int(f['samples']), start, ramp, w0, w1, end))
        plan = ExcitationPlan(str(d['kind']), tuple(segments), float(d['sample_rate_hz']))
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        raise ConfigError(f'not an excitation plan: {exc}') from exc
    if not plan.segments or not (plan.sample_rate_hz > 0 and math.isfinite(plan.sample_rate_hz)):
        raise ConfigError('not an excitation plan: no segments or no sample rate')
    return plan
