"""Phasors at exact lines and the FRF points of a segment's window, with their quality.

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
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from his_control.core.units import NS
from his_control.core.errors import SampleError
from his_control.core.fvi.excitation import Segment

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
IntArray = NDArray[np.int64]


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
    periods; amplitudes of the input and output lines; ``segment`` it came from and that
    segment's ``kind`` ('probe' points are never fitted; '' when not known, e.g. an old
    points file).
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
    kind: str = ''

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
                     seg.index, seg.kind) for k in range(lines.size)]
