"""Forced vibration identification (FVI): excitation design, FRF at exact lines, the sweep.

Excitations, both designed so the measured window holds whole periods of every excited line in
a whole number of samples at the measurement rate ``fs`` (the FFT line is exact, no leakage):

* ``stepped``: one sine per segment at ``f = M fs / N``: ``M`` whole periods in ``N`` whole
  samples, ``N = round(M fs / f_requested)`` (the frequency moves by at most ``f / 2N``);
* ``multisine``: one periodic segment with lines at harmonics ``h_k f0``, ``f0 = fs / N0``
  (``N0`` samples a period), equal amplitudes, Schroeder phases refined by clipping (a low
  crest factor ``max|u| / rms(u)``), measured over ``M`` whole periods.

Each segment: raised-cosine ramp in, settle (the transient dies), the window of ``M`` whole
periods, ramp out. The moment (N·m) is ``u(t) = e(t) sum_k a_k sin(w_k (t - t_w) + phi_k)``
with ``t_w`` the window start and ``e`` the envelope (0 -> 1 -> 0).

Phasors: ``x(t) = Re(X e^{j w (t - t_w)})``, i.e. over whole periods
``X = (2/T) int_window x(t) e^{-j w (t - t_w)} dt``.

* Sampled signals (the measured roll): least squares on ``cos``, ``sin`` of every line and a
  constant. For uniform samples covering whole periods the regressors are orthogonal and the
  estimate equals the DFT bin: ``X = 2 F[M] / N`` (a multisine line ``h``: bin ``M h``). Missing
  or jittered samples are still fitted exactly for a sum of sines.
* Held signals (a command held until the next one, as the rig applies it): the integral
  above, exact per hold interval, so the hold's half-sample delay is part of ``U``. A measured
  moment that reports the value in force over the interval *before* its stamp (sim_rig's
  ``sim/truth``: the moment is constant over each publish period) is the same integral with
  each value moved to the previous stamp (``hold_before``).

At each line ``G = Y / U``, with two quality figures: the coherence over the ``M`` periods
``gamma^2 = |sum_m U_m^* Y_m|^2 / (sum |U_m|^2 sum |Y_m|^2)`` (1 noiseless, lower with noise or
an unsettled transient), and the complex standard uncertainty
``u(G) = sqrt(u(Y)^2 + |G|^2 u(U)^2) / |U|`` (rms of ``|G_est - G|``) from the least-squares
residual variance ``s^2``: ``u(Y)^2 = s^2 (C_cc + C_ss)``, ``C = (X^T X)^-1`` (uniform whole
periods: ``4 s^2 / N``).

:class:`FviSession` is the sweep as a pure state machine, driven with time stamps (integer ns):
``command(t)`` gives the moment to apply, ``on_roll(t, roll)`` takes measurements and checks the
safety limit, ``drain_events()`` says what happened. A node or a simulation loop drives it.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from his_control.core.errors import ConfigError, SampleError
from his_control.core.lvdt.geometry import roll_from_displacements
from his_control.core.params import Params, nested, param
from his_control.core.rig import RigOutputs, RigSimulator
from his_control.core.tf_fit import FitParams
from his_control.sim.lvdt_sensor import LvdtSimParams

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
IntArray = NDArray[np.int64]

NS = 1_000_000_000

EXCITATIONS = ('stepped', 'multisine')
ROLL_TYPES = ('vector3', 'joint_state')
INPUT_SOURCES = ('commanded', 'joint_state')
INPUT_SAMPLINGS = ('hold_before', 'point')
MODEL_UNITS = ('si', 'paper')
#: Model file units for MODEL_UNITS: (input, output).
UNITS = {'si': ('N*m', 'rad'), 'paper': ('kN*m', 'deg')}


@dataclass(frozen=True)
class FviParams(Params):
    """The forced vibration identification (node ``fvi_sweep``; offline analysis alike)."""

    excitation: str = param('stepped', 'stepped: one sine per frequency; multisine: all '
                            'lines at once (periodic, low crest factor)', choices=EXCITATIONS)
    count: int = param(20, 'frequencies (stepped) or lines (multisine), log-spaced',
                       lo=1, hi=1000)
    f_min_hz: float = param(0.1, 'lowest frequency (multisine: its base frequency)',
                            lo=1e-3, hi=1e4)
    f_max_hz: float = param(10.0, 'highest frequency', lo=1e-3, hi=1e4)
    amplitude_nm: float = param(5.0, 'roll moment: sine amplitude (stepped) or peak '
                                '(multisine)', lo=0.0, lo_open=True, hi=1e6)
    settle_periods: float = param(1.0, 'stepped: after the ramp-in wait at least this many '
                                  'periods before measuring', lo=0.0, hi=1e4)
    settle_min_s: float = param(8.0, 'and at least this long: the transient decays in time, '
                                'not in periods (multisine: this alone)', lo=0.0, hi=1e5)
    measure_periods: int = param(4, 'whole periods measured (multisine: base periods); two or '
                                 'more for the coherence', lo=2, hi=100000)
    measure_min_s: float = param(2.0, 'measure at least this long (periods rounded up)',
                                 lo=0.0, hi=1e5)
    ramp_periods: float = param(2.0, 'raised-cosine ramp in and out, periods of the segment',
                                lo=0.0, hi=1e4)
    ramp_max_s: float = param(2.0, 'a ramp lasts at most this long', lo=0.0, hi=1e4)
    sample_rate_hz: float = param(200.0, 'rate of the roll measurement: a window holds whole '
                                  'samples at this rate', lo=1.0, hi=1e6)
    publish_rate_hz: float = param(200.0, 'rate the roll moment is published at', lo=1.0,
                                   hi=1e6)
    roll_limit_deg: float = param(6.0, 'safety: |roll| beyond this aborts the sweep',
                                  lo=0.0, lo_open=True, hi=90.0)
    abort_ramp_s: float = param(0.5, 'on abort the moment ramps linearly to zero over this '
                                'time', lo=0.0, hi=60.0)
    roll_timeout_s: float = param(0.5, 'abort when the newest roll measurement is older than '
                                  'this', lo=1e-3, hi=60.0)
    start_timeout_s: float = param(10.0, 'abort when no roll measurement arrives, or fewer '
                                   'than min_subscribers listen, within this time of the '
                                   'start', lo=1e-3, hi=3600.0)
    future_stamp_tolerance_s: float = param(0.02, 'a roll or moment measurement stamped more '
                                            'than this ahead of the node clock is refused '
                                            '(counted): it would pin the measurement-lost '
                                            'check', lo=0.0, hi=10.0)
    min_subscribers: int = param(1, 'excite only while the moment has at least this many '
                                 'matched subscribers (the rig); fewer mid-sweep aborts with '
                                 'the ramp (0: do not wait)', lo=0, hi=1000)
    roll_topic: str = param('roll/measured', 'topic of the measured roll')
    roll_type: str = param('vector3', 'vector3: Vector3Stamped vector.x (rad); joint_state: '
                           'JointState position of roll_joint', choices=ROLL_TYPES)
    roll_joint: str = param('roll', 'joint_state roll: the joint name')
    input_source: str = param('commanded', 'commanded: the published moment, held; '
                              'joint_state: a measured moment (effort of input_joint on '
                              'input_topic)', choices=INPUT_SOURCES)
    input_topic: str = param('sim/truth', 'measured moment topic (input_source joint_state)')
    input_joint: str = param('roll_actuator', 'measured moment joint (effort, N*m)')
    input_sampling: str = param('hold_before', 'measured moment: hold_before (each value was '
                                'in force over the interval before its stamp, as sim_rig '
                                'reports it) or point (samples of a smooth moment)',
                                choices=INPUT_SAMPLINGS)
    model_units: str = param('si', 'units of the identified model file: si (rad per N*m) '
                             "or paper (deg per kN*m, the paper's T0)", choices=MODEL_UNITS)
    reference_model: str = param('', 'model file drawn beside the fit and compared '
                                 '(empty: none)')
    output_dir: str = param('bags/fvi', 'results go to <output_dir>/<timestamp>/')
    autostart: bool = param(False, 'configure and activate at start-up (no lifecycle '
                            'manager needed); the rig moves at once', read_only=True)
    fit: FitParams = nested(FitParams)

    def check(self) -> None:
        if self.f_max_hz < self.f_min_hz:
            raise ConfigError(f'f_max_hz={self.f_max_hz} is below f_min_hz={self.f_min_hz}')
        if self.count > 1 and self.f_max_hz == self.f_min_hz:
            raise ConfigError(f'count={self.count} frequencies need f_max_hz > f_min_hz')
        for name in ('sample_rate_hz', 'publish_rate_hz'):
            rate = getattr(self, name)
            if self.f_max_hz >= 0.25 * rate:
                raise ConfigError(f'f_max_hz={self.f_max_hz} needs {name} above '
                                  f'{4.0 * self.f_max_hz} (4 samples a period or more)')


# --- excitation design -----------------------------------------------------------------------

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
        peak = 0.0
        for seg in self.segments:
            n = max(64, 8 * seg.samples // max(seg.periods, 1))
            tau = np.arange(n) / (n * seg.base_hz)
            u = sum(a * np.sin(2 * np.pi * f * tau + p) for f, a, p in
                    zip(seg.lines_hz, seg.amplitudes_nm, seg.phases_rad))
            peak = max(peak, float(np.max(np.abs(u))))
        return peak


def _s_to_ns(t_s: float) -> int:
    return int(round(t_s * NS))


def stepped_plan(params: FviParams) -> ExcitationPlan:
    """One segment per log-spaced frequency, each moved to ``f = M fs / N`` (module doc)."""
    fs = params.sample_rate_hz
    wanted = np.geomspace(params.f_min_hz, params.f_max_hz, params.count)
    segments: list[Segment] = []
    cursor = 0
    used: set[int] = set()
    for f_req in wanted:
        periods = max(params.measure_periods, math.ceil(params.measure_min_s * f_req - 1e-9))
        samples = int(round(periods * fs / f_req))
        f = periods * fs / samples
        key = round(f * 1e9)
        if key in used:
            continue  # two requests fell on the same quantised frequency
        used.add(key)
        ramp = _s_to_ns(min(params.ramp_periods / f, params.ramp_max_s))
        settle = _s_to_ns(max(params.settle_periods / f, params.settle_min_s))
        window = _s_to_ns(samples / fs)
        start = cursor
        w0 = start + ramp + settle
        w1 = w0 + window
        end = w1 + ramp
        segments.append(Segment(len(segments), 'sine', (float(f),),
                                (params.amplitude_nm,), (0.0,), float(f), periods, samples,
                                start, ramp, w0, w1, end))
        cursor = end
    return ExcitationPlan('stepped', tuple(segments), fs)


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
    """ConfigError when no excitation plan fits ``params`` (fast: no phase optimisation)."""
    if params.excitation == 'multisine':
        multisine_lines(params)
    else:
        stepped_plan(params)


def multisine_plan(params: FviParams) -> ExcitationPlan:
    """One periodic segment: ``count`` log-spaced harmonics of ``f0 ~ f_min`` up to ``f_max``."""
    fs = params.sample_rate_hz
    n0, f0, harmonics = multisine_lines(params)
    phases, _ = multisine_phases(harmonics, max(n0, 16 * harmonics[-1]))
    tau = np.arange(n0 * 8) / (n0 * 8 * f0)
    unit = np.sin(2 * np.pi * f0 * np.outer(tau, harmonics) + phases).sum(axis=1)
    a = params.amplitude_nm / float(np.max(np.abs(unit)))
    periods = max(params.measure_periods, math.ceil(params.measure_min_s * f0 - 1e-9))
    ramp = _s_to_ns(min(params.ramp_periods / f0, params.ramp_max_s))
    settle = _s_to_ns(params.settle_min_s)
    window = _s_to_ns(periods * n0 / fs)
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


# --- phasors at exact lines ------------------------------------------------------------------

@dataclass(frozen=True)
class LinePhasors:
    """Phasors (K,) at the lines, their complex standard uncertainties (K,), sample count."""

    values: ComplexArray
    std: FloatArray
    samples: int


def sampled_phasors(t_ns: IntArray, x: FloatArray, lines_hz: FloatArray, origin_ns: float,
                    t0_ns: float, t1_ns: float) -> LinePhasors:
    """Least-squares phasors of point samples ``x`` at ``t_ns`` in ``[t0_ns, t1_ns)``.

    Model ``x = c + sum_k (p_k cos(w_k tau) + q_k sin(w_k tau))``, ``tau = t - origin``;
    phasor ``X_k = p_k - j q_k``. Uncertainty from the residual variance (module doc).
    """
    t = np.asarray(t_ns)
    sel = (t >= t0_ns) & (t < t1_ns)
    tau = (t[sel] - origin_ns) / NS
    y = np.asarray(x, dtype=float)[sel]
    k = len(lines_hz)
    n_par = 2 * k + 1
    if y.size < n_par + 1:
        raise SampleError(f'window [{t0_ns / NS:.3f}, {t1_ns / NS:.3f}) s holds {y.size} '
                          f'sample(s); {n_par + 1} needed for {k} line(s)')
    arg = 2.0 * np.pi * np.outer(tau, np.asarray(lines_hz, dtype=float))
    X = np.empty((y.size, n_par))
    X[:, 0:2 * k:2] = np.cos(arg)
    X[:, 1:2 * k:2] = np.sin(arg)
    X[:, -1] = 1.0
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ coef
    s2 = float(resid @ resid) / (y.size - n_par)
    C = np.linalg.inv(X.T @ X)
    var = s2 * (np.diag(C)[0:2 * k:2] + np.diag(C)[1:2 * k:2])
    return LinePhasors(coef[0:2 * k:2] - 1j * coef[1:2 * k:2], np.sqrt(var), int(y.size))


def held_phasors(t_ns: IntArray, u: FloatArray, lines_hz: FloatArray, origin_ns: float,
                 t0_ns: float, t1_ns: float) -> LinePhasors:
    """Exact phasors of a held signal: ``u[j]`` from ``t_ns[j]`` until ``t_ns[j + 1]``.

    ``X_k = (2/T) sum_j u_j int_{a_j}^{b_j} e^{-j w_k (t - origin)} dt`` over the parts
    ``[a_j, b_j)`` of the hold intervals inside the window ``[t0, t1)``, ``T = t1 - t0``.
    The last value holds to the end of the window. SampleError if no value is in force at t0.
    """
    t = np.asarray(t_ns, dtype=float)
    v = np.asarray(u, dtype=float)
    if t.size == 0 or t[0] > t0_ns:
        raise SampleError(f'no held value in force at the window start {t0_ns / NS:.3f} s')
    first = int(np.searchsorted(t, t0_ns, side='right')) - 1
    last = int(np.searchsorted(t, t1_ns, side='left'))
    starts = np.maximum(t[first:last], t0_ns)
    ends = np.minimum(np.r_[t[first + 1:last], t1_ns], t1_ns)
    vals = v[first:last]
    w = 2.0 * np.pi * np.asarray(lines_hz, dtype=float)
    a = (starts - origin_ns) / NS
    b = (ends - origin_ns) / NS
    # int_a^b e^{-j w t} dt = (e^{-j w a} - e^{-j w b}) / (j w), for every line (columns).
    parts = (np.exp(-1j * np.outer(a, w)) - np.exp(-1j * np.outer(b, w))) / (1j * w)
    T = (t1_ns - t0_ns) / NS
    values = (2.0 / T) * (vals @ parts)
    return LinePhasors(values, np.zeros(w.size), int(vals.size))


@dataclass
class Signal:
    """A recorded signal: stamps (ns), values, and how to read them.

    ``kind``: 'sampled' (point samples), 'held' (each value from its stamp to the next) or
    'hold_before' (each value over the interval from the previous stamp to its own).
    """

    kind: str
    t_ns: list[int] = field(default_factory=list)
    values: list[float] = field(default_factory=list)

    def add(self, t_ns: int, value: float) -> None:
        """Append a sample (stamps must not go back: older ones are ignored)."""
        if self.t_ns and t_ns < self.t_ns[-1]:
            return
        self.t_ns.append(int(t_ns))
        self.values.append(float(value))

    def window(self, t0_ns: float, t1_ns: float) -> Signal:
        """The samples of ``[t0_ns, t1_ns]`` and two either side (the holds need them)."""
        a = max(bisect.bisect_left(self.t_ns, t0_ns) - 2, 0)
        b = bisect.bisect_right(self.t_ns, t1_ns) + 2
        return Signal(self.kind, self.t_ns[a:b], self.values[a:b])

    def arrays(self) -> tuple[IntArray, FloatArray]:
        """Stamps (N,) int64 and values (N,) float."""
        return np.asarray(self.t_ns, dtype=np.int64), np.asarray(self.values, dtype=float)

    def phasors(self, lines_hz: FloatArray, origin_ns: float, t0_ns: float,
                t1_ns: float) -> LinePhasors:
        """Phasors over ``[t0_ns, t1_ns)`` by the rule of ``kind``."""
        t, v = self.arrays()
        if self.kind == 'hold_before':
            return held_phasors(t[:-1], v[1:], lines_hz, origin_ns, t0_ns, t1_ns)
        fn = held_phasors if self.kind == 'held' else sampled_phasors
        return fn(t, v, lines_hz, origin_ns, t0_ns, t1_ns)


@dataclass(frozen=True)
class FrfPoint:
    """One identified point: ``g`` = Y/U (output units per input unit) at ``f_hz``.

    ``std``: complex standard uncertainty of ``g`` (same units); ``coherence`` over the
    periods; amplitudes of the input and output lines; ``segment`` it came from.
    """

    f_hz: float
    g: complex
    std: float
    coherence: float
    input_amplitude: float
    output_amplitude: float
    periods: int
    samples: int
    segment: int = 0

    @property
    def omega_rad_s(self) -> float:
        """Angular frequency (rad/s)."""
        return 2.0 * math.pi * self.f_hz

    @property
    def magnitude(self) -> float:
        """|G|."""
        return abs(self.g)

    @property
    def phase_deg(self) -> float:
        """Phase of G (deg, -180..180)."""
        return math.degrees(math.atan2(self.g.imag, self.g.real))

    @property
    def snr_db(self) -> float:
        """20 log10(|G| / u(G)): how far the point stands above its uncertainty."""
        return 20.0 * math.log10(abs(self.g) / self.std) if self.std > 0 else math.inf


def estimate_segment(seg: Segment, plan_start_ns: int, inp: Signal,
                     out: Signal) -> list[FrfPoint]:
    """The FRF points of one segment's window (module doc); SampleError if data are missing."""
    lines = np.asarray(seg.lines_hz)
    w0 = plan_start_ns + seg.window_start_ns
    w1 = plan_start_ns + seg.window_end_ns
    inp, out = inp.window(w0, w1), out.window(w0, w1)
    U = inp.phasors(lines, w0, w0, w1)
    Y = out.phasors(lines, w0, w0, w1)
    if Y.samples < 0.25 * seg.samples:
        # Least squares stays unbiased with lost samples (only noisier, as u(G) says); with
        # three quarters gone something is wrong upstream.
        raise SampleError(f'segment {seg.index + 1}: {Y.samples} roll samples in the window, '
                          f'{seg.samples} expected')
    if np.any(U.values == 0.0):
        raise SampleError(f'segment {seg.index + 1}: no input at a line')
    if inp.kind == 'hold_before':
        # A value held back to the previous stamp is wrong across a gap (lost samples): the
        # window is refused when gaps cover more than 5 % of it.
        t, _ = inp.arrays()
        t = t[(t >= w0) & (t <= w1)]
        dt = np.diff(t)
        if dt.size:
            nominal = float(np.median(dt))
            gaps = float(np.sum(dt[dt > 1.5 * nominal] - nominal))
            if gaps > 0.05 * (w1 - w0):
                raise SampleError(f'segment {seg.index + 1}: moment samples missing over '
                                  f'{100 * gaps / (w1 - w0):.0f} % of the window')
    period = (w1 - w0) / seg.periods
    cross = np.zeros(lines.size, dtype=complex)
    pu = np.zeros(lines.size)
    py = np.zeros(lines.size)
    for m in range(seg.periods):
        a, b = w0 + m * period, w0 + (m + 1) * period
        um = inp.phasors(lines, w0, a, b).values
        ym = out.phasors(lines, w0, a, b).values
        cross += np.conj(um) * ym
        pu += np.abs(um) ** 2
        py += np.abs(ym) ** 2
    coherence = np.abs(cross) ** 2 / np.maximum(pu * py, 1e-300)
    g = Y.values / U.values
    std = np.sqrt(Y.std ** 2 + np.abs(g) ** 2 * U.std ** 2) / np.abs(U.values)
    return [FrfPoint(float(lines[k]), complex(g[k]), float(std[k]), float(coherence[k]),
                     float(abs(U.values[k])), float(abs(Y.values[k])), seg.periods, Y.samples,
                     seg.index) for k in range(lines.size)]


# --- the sweep as a state machine ------------------------------------------------------------

IDLE, WAITING, RUNNING, ABORTING, ABORTED, DONE = (
    'idle', 'waiting', 'running', 'aborting', 'aborted', 'done')


@dataclass(frozen=True)
class FviEvent:
    """Something the driver should tell: kind, when (ns), level ('info', 'warn', 'error')."""

    kind: str
    t_ns: int
    level: str
    message: str


@dataclass(frozen=True)
class FviProgress:
    """Where the sweep is: segment n of N (1-based; 0 before the first), time left (s)."""

    state: str
    segment: int
    segments: int
    f_hz: float
    amplitude_nm: float
    time_left_s: float
    points: int
    reason: str
    peak_roll_deg: float


class FviSession:
    """One identification run, pure: feed it times and measurements, apply what it returns.

    States: idle -> waiting (for a fresh roll measurement) -> running -> done; from waiting or
    running, a roll beyond ``roll_limit_deg``, a lost roll measurement or :meth:`abort` lead to
    aborting (the moment ramps linearly to zero over ``abort_ramp_s``) -> aborted.
    Records: ``moment`` (the FRF's input: the commands held, or a measured moment), ``roll``
    (rad), ``commands`` (what was commanded, held); ``points`` the estimates so far.
    """

    def __init__(self, params: FviParams, plan: ExcitationPlan | None = None) -> None:
        self.params = params
        self.plan = plan if plan is not None else build_plan(params)
        if not self.plan.segments:
            raise ConfigError('the excitation plan is empty')
        self.state = IDLE
        self.reason = ''
        self.points: list[FrfPoint] = []
        if params.input_source == 'commanded':
            self.moment = Signal('held')
        else:
            self.moment = Signal('sampled' if params.input_sampling == 'point' else 'hold_before')
        self.roll = Signal('sampled')
        self.commands = Signal('held')
        self.start_ns: int | None = None
        self.plan_start_ns: int | None = None
        self._events: list[FviEvent] = []
        self._limit_rad = math.radians(params.roll_limit_deg)
        self._now = 0
        self._segment = -1
        self._pending = 0
        self._last_roll_ns: int | None = None
        self._last_input_ns: int | None = None
        self.abort_ns: int | None = None
        self._abort_from = 0.0
        self._last_u = 0.0
        self._peak_roll = 0.0
        self._listeners = 0 if params.min_subscribers > 0 else None

    # --- driving ---------------------------------------------------------------------------
    def start(self, t_ns: int) -> None:
        """Begin: wait for a fresh roll measurement and the subscribers, then excite."""
        if self.state != IDLE:
            raise ConfigError(f'the sweep cannot start from state {self.state}')
        self.start_ns = self._now = t_ns
        self.state = WAITING
        need = self.params.min_subscribers
        self._emit('waiting', 'info', 'waiting for a roll measurement' + (
            f' and {need} subscriber(s) of the moment' if need else ''))

    def set_subscribers(self, count: int) -> None:
        """How many subscribers the published moment has now (the driver's matched count).

        The sweep excites only once ``min_subscribers`` listen; fewer while it excites abort
        it (the ramp runs for whoever still listens): a rig that is gone is not identified.
        """
        if self._listeners is None:
            return
        self._listeners = int(count)
        need = self.params.min_subscribers
        if self.state == RUNNING and count < need:
            self.abort(self._now, f'the moment has {count} subscriber(s), fewer than '
                       f'min_subscribers={need}: the rig stopped listening')

    def abort(self, t_ns: int, reason: str, ramp: bool = True) -> None:
        """Stop exciting: ramp the moment to zero over ``abort_ramp_s`` and say why.

        ``ramp=False`` stops at once (the moment is zero from now): the driver can no longer
        command, e.g. a node being deactivated.
        """
        if self.state == ABORTING and not ramp:
            self._stop(t_ns)
            return
        if self.state not in (WAITING, RUNNING):
            return
        t_ns = max(int(t_ns), self._now)
        self._now = t_ns
        self.reason = reason
        self.abort_ns = t_ns
        self._abort_from = self._last_u
        self.state = ABORTING
        self._emit('abort', 'error', f'sweep aborted: {reason}')
        if not ramp or self.params.abort_ramp_s <= 0.0 or self._abort_from == 0.0:
            self._stop(t_ns)

    def command(self, t_ns: int) -> float:
        """The roll moment (N·m) to apply from ``t_ns`` until the next call."""
        t_ns = max(int(t_ns), self._now)
        self._now = t_ns
        was_active = self.state in (RUNNING, ABORTING)
        if self.state == WAITING:
            self._try_begin(t_ns)
        u = 0.0
        if self.state == RUNNING and self.plan_start_ns is not None:
            timeout = self.params.roll_timeout_s * NS
            last_in = self._last_input_ns if self._last_input_ns is not None else \
                self.plan_start_ns
            if self._last_roll_ns is not None and t_ns - self._last_roll_ns > timeout:
                self.abort(t_ns, f'roll measurement lost: none for '
                           f'{(t_ns - self._last_roll_ns) / NS:.3f} s')
            elif self.moment.kind != 'held' and t_ns - last_in > timeout:
                self.abort(t_ns, f'moment measurement lost: none on '
                           f'{self.params.input_topic} for {(t_ns - last_in) / NS:.3f} s')
            else:
                u = self._excitation(t_ns - self.plan_start_ns)
        if self.state == ABORTING:
            ramp = self.params.abort_ramp_s * NS
            since = t_ns - (self.abort_ns if self.abort_ns is not None else t_ns)
            frac = min(1.0, 1.0 - since / ramp) if ramp > 0 else 0.0
            if frac <= 0.0:
                self._stop(t_ns)
            else:
                u = self._abort_from * frac
        self._last_u = u
        if was_active or self.state in (RUNNING, ABORTING):
            # The record holds every command applied, and the zero that ends it.
            self.commands.add(t_ns, u)
            if self.moment.kind == 'held':
                self.moment.add(t_ns, u)
        self._collect()
        return u

    def _try_begin(self, t_ns: int) -> None:
        fresh = self._last_roll_ns is not None and \
            t_ns - self._last_roll_ns <= self.params.roll_timeout_s * NS
        heard = self._listeners is None or self._listeners >= self.params.min_subscribers
        if fresh and heard:
            self.plan_start_ns = t_ns
            self.state = RUNNING
            self._emit('started', 'info',
                       f'{self.plan.kind} excitation: {len(self.plan.segments)} segment(s), '
                       f'{self.plan.duration_ns / NS:.1f} s of rig time')
        elif t_ns - (self.start_ns if self.start_ns is not None else t_ns) > \
                self.params.start_timeout_s * NS:
            missing = [] if fresh else [f'no roll measurement on {self.params.roll_topic}']
            if not heard:
                missing.append(f'{self._listeners} of min_subscribers='
                               f'{self.params.min_subscribers} subscriber(s) of the moment')
            self.abort(t_ns, f'{" and ".join(missing)} within '
                       f'{self.params.start_timeout_s:g} s')

    def on_roll(self, t_ns: int, roll_rad: float) -> None:
        """A roll measurement (rad) stamped ``t_ns``; checks the safety limit."""
        if not math.isfinite(roll_rad):
            self._emit('warning', 'warn', f'non-finite roll {roll_rad} ignored')
            return
        self._last_roll_ns = int(t_ns) if self._last_roll_ns is None else \
            max(self._last_roll_ns, int(t_ns))
        if self.state in (RUNNING, ABORTING):
            self.roll.add(t_ns, roll_rad)
            self._peak_roll = max(self._peak_roll, abs(roll_rad))
        if self.state in (WAITING, RUNNING) and abs(roll_rad) > self._limit_rad:
            # The ramp runs on the command clock: it starts from the last command's time
            # (a measurement's stamp may run ahead of it).
            self.abort(self._now, f'roll {math.degrees(roll_rad):.2f} deg beyond the limit '
                       f'{self.params.roll_limit_deg:g} deg')
        self._collect()

    def on_input(self, t_ns: int, moment_nm: float) -> None:
        """A measured roll moment (N·m) stamped ``t_ns`` (input_source joint_state)."""
        if self.moment.kind != 'held' and math.isfinite(moment_nm) and \
                self.state in (RUNNING, ABORTING):
            self._last_input_ns = int(t_ns) if self._last_input_ns is None else \
                max(self._last_input_ns, int(t_ns))
            self.moment.add(t_ns, moment_nm)
            self._collect()

    def drain_events(self) -> list[FviEvent]:
        """Events since the last call, oldest first."""
        out, self._events = self._events, []
        return out

    # --- state -----------------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        """True once done or aborted (the moment is zero from then on)."""
        return self.state in (DONE, ABORTED)

    def progress(self) -> FviProgress:
        """Where the sweep is now."""
        segs = self.plan.segments
        i = self._segment
        seg = segs[i] if 0 <= i < len(segs) else None
        if self.plan_start_ns is None:
            left = self.plan.duration_ns / NS
        elif self.state in (RUNNING,):
            left = max(0.0, (self.plan.duration_ns - (self._now - self.plan_start_ns)) / NS)
        else:
            left = 0.0
        f = seg.lines_hz[0] if seg is not None and seg.kind == 'sine' else float('nan')
        amp = seg.amplitudes_nm[0] if seg is not None and seg.kind == 'sine' else \
            self.params.amplitude_nm
        return FviProgress(self.state, i + 1, len(segs), f, amp, left, len(self.points),
                           self.reason, math.degrees(self._peak_roll))

    # --- internals -------------------------------------------------------------------------
    def _emit(self, kind: str, level: str, message: str) -> None:
        self._events.append(FviEvent(kind, self._now, level, message))

    def _stop(self, t_ns: int) -> None:
        self.state = ABORTED
        self._last_u = 0.0
        self._emit('stopped', 'error', f'excitation at zero after abort: {self.reason}')

    def _excitation(self, t_off: int) -> float:
        segs = self.plan.segments
        i = max(self._segment, 0)
        while i < len(segs) and t_off >= segs[i].end_ns:
            i += 1
        if i >= len(segs):
            return 0.0
        if i != self._segment and t_off >= segs[i].start_ns:
            self._segment = i
            seg = segs[i]
            self._peak_roll = 0.0
            what = (f'{seg.lines_hz[0]:.4g} Hz, {seg.amplitudes_nm[0]:.3g} N*m'
                    if seg.kind == 'sine' else
                    f'{len(seg.lines_hz)} lines {seg.lines_hz[0]:.4g}-{seg.lines_hz[-1]:.4g} '
                    f'Hz, peak {self.params.amplitude_nm:.3g} N*m')
            left = (self.plan.duration_ns - t_off) / NS
            self._emit('segment', 'info', f'step {i + 1}/{len(segs)}: {what}; {seg.periods} '
                       f'periods measured; {left:.0f} s of rig time left')
        return segs[i].moment(t_off)

    def _collect(self) -> None:
        """Estimate every segment whose window the records now cover."""
        if self.plan_start_ns is None or self.state not in (RUNNING,):
            return
        segs = self.plan.segments
        while self._pending < len(segs):
            seg = segs[self._pending]
            w1 = self.plan_start_ns + seg.window_end_ns
            have_out = bool(self.roll.t_ns) and self.roll.t_ns[-1] >= w1
            have_in = bool(self.moment.t_ns) and self.moment.t_ns[-1] >= w1
            if not (have_out and have_in):
                break
            try:
                points = estimate_segment(seg, self.plan_start_ns, self.moment, self.roll)
            except SampleError as exc:
                self._emit('warning', 'warn', f'segment {seg.index + 1} lost: {exc}')
                points = []
            self.points.extend(points)
            if points and points[0].samples < 0.9 * seg.samples:
                self._emit('warning', 'warn', f'segment {seg.index + 1}: '
                           f'{points[0].samples} of {seg.samples} roll samples')
            for p in points:
                self._emit('point', 'info',
                           f'{p.f_hz:.4g} Hz: |G| {p.magnitude:.4g}, phase '
                           f'{p.phase_deg:.1f} deg, coherence {p.coherence:.4f}, '
                           f'SNR {p.snr_db:.1f} dB')
            self._pending += 1
        if self._pending >= len(segs) and \
                self._now - self.plan_start_ns >= self.plan.duration_ns:
            self.state = DONE
            self._emit('done', 'info', f'sweep done: {len(self.points)} point(s)')


# --- driving the simulated rig (tests, benchmarks; no ROS) -----------------------------------

def measured_roll(out: RigOutputs, lvdt: LvdtSimParams) -> float | None:
    """Roll (rad) from the two simulated LVDT voltages, as the lvdt driver would compute it.

    ``z = (v - offset) / sensitivity`` per side, then ``asin((z_l - z_r) / 2a)``; None when a
    sensor gave no usable sample.
    """
    if out.lvdt_left_v is None or out.lvdt_right_v is None:
        return None
    zl = (out.lvdt_left_v - lvdt.offset_v) / lvdt.sensitivity_v_per_m
    zr = (out.lvdt_right_v - lvdt.offset_v) / lvdt.sensitivity_v_per_m
    try:
        return roll_from_displacements(zl, zr, lvdt.lever_arm_m)
    except SampleError:
        return None


def run_on_rig(session: FviSession, rig: RigSimulator, max_rig_s: float | None = None,
               truth: bool = False, observer: Callable[[RigOutputs], None] | None = None,
               tail_s: float = 0.0) -> float:
    """Run ``session`` to its end on ``rig``; returns the rig time it took (s).

    The moment is offered every ``physics_rate / publish_rate`` physics steps and held by the
    rig; the roll (from the LVDT voltages, or the true roll with ``truth``) is fed at the rig's
    publish rate, and every sample goes to ``observer``. After the end the loop goes on for
    ``tail_s`` (commands zero). ``max_rig_s`` (default: plan length + start timeout + 60 s)
    bounds the run: ConfigError beyond it.
    """
    p = rig.params
    ratio = p.physics_rate_hz / session.params.publish_rate_hz
    cmd_every = int(round(ratio))
    if cmd_every < 1 or abs(ratio - cmd_every) > 1e-9:
        raise ConfigError(f'publish_rate_hz={session.params.publish_rate_hz} must divide the '
                          f'rig physics_rate_hz={p.physics_rate_hz}')
    sample_every = p.steps_per_publish
    limit = max_rig_s if max_rig_s is not None else \
        session.plan.duration_ns / NS + session.params.start_timeout_s + 60.0
    t_begin = rig.t_ns
    t_end: int | None = None
    elapsed = 0.0
    session.start(rig.t_ns)
    session.set_subscribers(1)      # the simulated rig listens from the start
    k = 0
    while t_end is None or rig.t_ns < t_end:
        if k % cmd_every == 0:
            rig.offer_disturbance(session.command(rig.t_ns), rig.t_ns)
        rig.step()
        k += 1
        if k % sample_every == 0:
            out = rig.outputs()
            roll = out.roll_rad if truth else measured_roll(out, p.lvdt)
            if roll is not None:
                session.on_roll(out.t_ns, roll)
            if observer is not None:
                observer(out)
        if t_end is None and session.finished:
            t_end = rig.t_ns + int(round(tail_s * NS))
            elapsed = (rig.t_ns - t_begin) / NS
        if t_end is None and (rig.t_ns - t_begin) / NS > limit:
            raise ConfigError(f'the sweep did not finish within {limit:.0f} s of rig time '
                              f'(state {session.state})')
    return elapsed
