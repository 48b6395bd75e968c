"""Linear time-invariant models: transfer function, state-space realisation, exact ZOH and
the matching discrete process noise (Van Loan).

Conventions: polynomials highest power first (``num``, ``den``), continuous time.
The realisation used throughout the project is the *observability canonical form*: with
``y = C x``, ``C = [1, 0, ..., 0]`` and ``A`` a companion matrix, the states are the output and
its derivatives less the direct feed-through of the input. For T0 = (b1 s + b0)/(s^2 + a1 s + a0)::

    x1' = x2 + b1 u           (x1 = y, the roll angle)
    x2' = -a0 x1 - a1 x2 + (b0 - a1 b1) u

so ``x1`` is the roll angle and, with ``u = 0``, ``x2`` is the roll rate. A release from an
initial roll angle with zero rate is ``x = [phi0, 0, ...]``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal
from numpy.typing import NDArray

from his_control.core.errors import ModelError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TransferFunction:
    """A proper continuous-time SISO transfer function ``num(s)/den(s)``, monic denominator."""

    num: tuple[float, ...]
    den: tuple[float, ...]

    @staticmethod
    def from_coefficients(num: list[float] | tuple[float, ...] | FloatArray,
                          den: list[float] | tuple[float, ...] | FloatArray) -> TransferFunction:
        """Check and normalise coefficients (strip leading zeros, monic denominator)."""
        n = np.atleast_1d(np.asarray(num, dtype=float))
        d = np.atleast_1d(np.asarray(den, dtype=float))
        if n.ndim != 1 or d.ndim != 1 or n.size == 0 or d.size == 0:
            raise ModelError('num and den must be non-empty lists of numbers')
        if not (np.all(np.isfinite(n)) and np.all(np.isfinite(d))):
            raise ModelError('num and den must be finite numbers')
        n = np.trim_zeros(n, 'f')
        d = np.trim_zeros(d, 'f')
        if d.size == 0:
            raise ModelError('den is all zeros')
        if n.size == 0:
            raise ModelError('num is all zeros: the model has no gain')
        if d.size < 2:
            raise ModelError('den must have order 1 or more (a static gain is not a plant)')
        if n.size > d.size:
            raise ModelError(f'improper model: num order {n.size - 1} exceeds den order '
                             f'{d.size - 1}')
        lead = d[0]
        return TransferFunction(tuple(float(v) for v in n / lead),
                                tuple(float(v) for v in d / lead))

    @property
    def order(self) -> int:
        """Order of the denominator."""
        return len(self.den) - 1

    def poles(self) -> NDArray[np.complex128]:
        """Roots of the denominator, rad/s."""
        return np.roots(self.den).astype(np.complex128)

    def zeros(self) -> NDArray[np.complex128]:
        """Roots of the numerator, rad/s."""
        return np.roots(self.num).astype(np.complex128) if len(self.num) > 1 else \
            np.zeros(0, dtype=np.complex128)

    def dc_gain(self) -> float:
        """Value at s = 0 (infinite for a pole at the origin)."""
        if self.den[-1] == 0.0:
            return float('inf')
        return self.num[-1] / self.den[-1]

    def is_stable(self) -> bool:
        """True when every pole has a negative real part."""
        return bool(np.all(self.poles().real < 0.0))

    def require_stable(self, what: str) -> None:
        """ModelError (one line, with the poles) unless every pole is in the left half-plane.

        The rig's roll plant is stable (it has a spring); a model with a pole at or right of
        the imaginary axis is a wrong file or a failed identification.
        """
        if not self.is_stable():
            poles = ', '.join(f'{p.real:.4g}{p.imag:+.4g}j' for p in self.poles())
            raise ModelError(f'{what}: the plant model is not stable (poles {poles} rad/s; '
                             'every pole needs a negative real part)')

    def freqresp(self, omega_rad_s: FloatArray) -> NDArray[np.complex128]:
        """Complex response at the angular frequencies ``omega_rad_s`` (rad/s), shape (N,)."""
        s = 1j * np.asarray(omega_rad_s, dtype=float)
        return np.polyval(self.num, s) / np.polyval(self.den, s)

    def scaled(self, factor: float) -> TransferFunction:
        """The same dynamics with the gain multiplied by ``factor``."""
        return TransferFunction(tuple(factor * v for v in self.num), self.den)


@dataclass(frozen=True)
class StateSpace:
    """``x' = A x + B u``, ``y = C x + D u``; shapes (n, n), (n, m), (p, n), (p, m)."""

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray

    @property
    def n_states(self) -> int:
        """Number of states n."""
        return int(self.A.shape[0])


def observability_form(tf: TransferFunction) -> StateSpace:
    """Realise ``tf`` in observability canonical form (module docstring); x1 is the output.

    For den = s^n + a_{n-1} s^{n-1} + ... + a_0 and num padded to n+1 coefficients, the
    direct term is D = num[0]; B holds the first n Markov parameters of the strictly
    proper part, found from the recursion beta_k = c_k - sum_j a_j beta_{k-j}.
    """
    n = tf.order
    den = np.asarray(tf.den)
    num = np.zeros(n + 1)
    num[n + 1 - len(tf.num):] = tf.num
    d = num[0]
    c = num[1:] - d * den[1:]  # strictly proper numerator, highest power first, length n
    a = den[1:]                 # a_{n-1}, ..., a_0
    beta = np.zeros(n)
    for k in range(n):
        beta[k] = c[k] - sum(a[j] * beta[k - 1 - j] for j in range(k))
    A = np.zeros((n, n))
    A[:-1, 1:] = np.eye(n - 1)
    A[-1, :] = -a[::-1]
    B = beta.reshape(n, 1)
    C = np.zeros((1, n))
    C[0, 0] = 1.0
    D = np.array([[d]])
    return StateSpace(A, B, C, D)


def zoh(A: FloatArray, B: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold discretisation: Phi = e^{A dt}, Gamma = int_0^dt e^{A t} dt B.

    One matrix exponential of the block matrix [[A, B], [0, 0]] dt (Van Loan).
    """
    if not dt_s > 0.0:
        raise ModelError(f'dt must be positive, got {dt_s}')
    n, m = A.shape[0], B.shape[1]
    block = np.zeros((n + m, n + m))
    block[:n, :n] = A
    block[:n, n:] = B
    e = scipy.linalg.expm(block * dt_s)
    return e[:n, :n], e[:n, n:]


def van_loan_q(A: FloatArray, Qc: FloatArray, dt_s: float) -> FloatArray:
    """Discrete process noise ``Q_d = int_0^dt e^{A s} Q_c e^{A^T s} ds``, shape (n, n).

    Van Loan: ``expm([[-A, Q_c], [0, A^T]] h) = [[., F12], [0, F22]]``, ``Q(h) = F22^T F12``.
    The block holds ``e^{-A h}``, which overflows for a long step, so ``h = dt / 2^k`` with
    ``||A|| h <= 1`` and then k doublings ``Q(2h) = Q(h) + Phi(h) Q(h) Phi(h)^T``.
    """
    n = A.shape[0]
    norm = float(np.linalg.norm(A, 1)) * dt_s
    k = int(math.ceil(math.log2(norm))) if norm > 1.0 else 0
    h = dt_s / 2.0 ** k
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n] = -A
    block[:n, n:] = Qc
    block[n:, n:] = A.T
    e: FloatArray = scipy.linalg.expm(block * h)
    phi = e[n:, n:].T
    q = phi @ e[:n, n:]
    for _ in range(k):
        q = q + phi @ q @ phi.T
        phi = phi @ phi
    return 0.5 * (q + q.T)


def simulate(ss: StateSpace, u: FloatArray, dt_s: float,
             x0: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """Exact ZOH simulation; ``u`` shape (N,) or (N, m). Returns outputs (N, p), states (N, n).

    Sample k of the output is y(k dt) = C x_k + D u_k.
    """
    u2 = np.asarray(u, dtype=float).reshape(len(u), -1)
    phi, gam = zoh(ss.A, ss.B, dt_s)
    x = np.zeros(ss.n_states) if x0 is None else np.asarray(x0, dtype=float).copy()
    xs = np.empty((len(u2), ss.n_states))
    for k in range(len(u2)):
        xs[k] = x
        x = phi @ x + gam @ u2[k]
    ys = xs @ ss.C.T + u2 @ ss.D.T
    return ys, xs


def step_peak(tf: TransferFunction, duration_s: float | None = None) -> tuple[float, float]:
    """Largest |y| of the unit-step response and the time it occurs (s).

    The horizon defaults to 12 time constants of the slowest pole; the grid resolves the
    fastest oscillation with at least 400 points a period.
    """
    if not tf.is_stable():
        raise ModelError('step peak needs a stable model')
    return step_peak_ss(observability_form(tf), duration_s)


def step_peak_ss(ss: StateSpace, duration_s: float | None = None) -> tuple[float, float]:
    """:func:`step_peak` of a SISO state space (first input, first output).

    The horizon and grid come from the modes the step excites and the output sees: modes of
    ``A = V diag(lambda) V^-1`` whose residue ``(C V)_i (V^-1 B)_i`` is below 1e-9 of the
    largest are left out (the half-car's heave is not excited by a roll moment).
    """
    poles, V = np.linalg.eig(ss.A)
    if not np.all(poles.real < 0.0):
        raise ModelError('step peak needs a stable model')
    residues = np.abs((ss.C[:1] @ V)[0] * np.linalg.solve(V, ss.B[:, :1])[:, 0])
    if np.all(np.isfinite(residues)) and residues.max() > 0.0:
        poles = poles[residues > 1e-9 * residues.max()]
    slowest = float(np.min(np.abs(poles.real)))
    fastest = float(np.max(np.abs(poles)))
    horizon = duration_s if duration_s is not None else min(12.0 / slowest, 600.0)
    dt = min(2.0 * np.pi / fastest / 400.0, horizon / 2000.0)
    steps = int(np.ceil(horizon / dt)) + 1
    y, _ = simulate(ss, np.ones(steps), dt)
    k = int(np.argmax(np.abs(y[:, 0])))
    return float(abs(y[k, 0])), k * dt


def ss_freqresp(ss: StateSpace, omega_rad_s: FloatArray) -> NDArray[np.complex128]:
    """``C (j w I - A)^-1 B + D`` of a SISO state space at ``omega_rad_s`` (rad/s), shape (N,)."""
    eye = np.eye(ss.n_states)
    return np.array([(ss.C @ np.linalg.solve(1j * w * eye - ss.A, ss.B) + ss.D)[0, 0]
                     for w in np.asarray(omega_rad_s, dtype=float)], dtype=np.complex128)


def ss_to_tf(ss: StateSpace) -> TransferFunction:
    """The transfer function of a SISO state space (first input, first output).

    Numerator from ``scipy.signal.ss2tf``; its leading coefficients below the relative degree
    (found from the Markov parameters ``C A^k B``, zero to rounding) are set to exactly zero.
    """
    A, B, C, D = ss.A, ss.B[:, :1], ss.C[:1], ss.D[:1, :1]
    num, den = scipy.signal.ss2tf(A, B, C, D)
    num = np.array(num[0], dtype=float)
    n = ss.n_states
    if D[0, 0] == 0.0:
        scale = np.linalg.norm(C) * np.linalg.norm(B)
        a_norm = max(float(np.linalg.norm(A, 2)), 1.0)
        Ak_B = B.copy()
        num[0] = 0.0
        for k in range(n - 1):
            markov = float((C @ Ak_B)[0, 0])
            if abs(markov) > 1e-9 * scale * a_norm ** k:
                break
            num[k + 1] = 0.0
            Ak_B = A @ Ak_B
    return TransferFunction.from_coefficients(num, den)
