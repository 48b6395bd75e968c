"""LQR design on the augmented rig model (DESIGN.md section 4; the paper's eq. 7-10).

Augmented state, in this order (for a 2nd-order plant: the paper's [x_a, q, phi, int phi])::

    z = [x_a, x_n, ..., x_2, x_1, int x_1 dt]

``x_a`` is the actuator (piston) position, the integral of the motor speed command through the
ball screw (``x_a' = k_m u``, ``k_m = lead / 2 pi``; the speed loop's lag is left out of the
design); ``x_1 .. x_n`` are the plant's states in observability form (``x_1`` = roll angle,
``x_2`` = roll rate less the feed-through, see :mod:`his_control.core.lti`); the last state is
the integral of roll, so the loop drives the roll back to zero after a step (paper figure 11).
The net roll moment is ``w = d - g x_a`` (the rig's sign: a positive piston travel opposes a
positive roll). ``u = -K z`` with ``K = R^-1 B^T P`` from the continuous algebraic Riccati
equation ``A^T P + P A - P B R^-1 B^T P + Q = 0`` (scipy.linalg.solve_continuous_are).

Design units: the weights in Q act on the states in the units they are expressed in, so the
gains depend on them. ``paper``: roll in deg, moment in kN·m, piston in mm (the units the
paper's T0 was identified in); ``si``: rad, N·m, m. The gains are always also returned in SI
(``K_si``) for the controller: ``u [rad/s] = -K_si z_si``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal
from numpy.typing import NDArray

from his_control.core.errors import ConfigError, ModelError
from his_control.core.lti import FloatArray, TransferFunction, observability_form
from his_control.core.params import Params, param
from his_control.core.rig_description import RigDescription

#: the rig description's defaults (config/rig.yaml states the rig's own values)
RIG = RigDescription()

#: Q diagonals of the paper for a 2nd-order plant (eq. 7 and 9): [x_a, q, phi, int phi].
PRESETS: dict[str, tuple[float, float, float, float]] = {
    'moderate': (1.0, 1.0, 1e3, 1e5),
    'aggressive': (1.0, 1.0, 1e3, 1e7),
}
#: design units -> (piston scale per m, roll scale per rad, moment scale per N·m)
DESIGN_UNITS: dict[str, tuple[float, float, float]] = {
    'paper': (1000.0, 180.0 / math.pi, 1e-3),
    'si': (1.0, 1.0, 1.0),
}


@dataclass(frozen=True)
class LqrDesignParams(Params):
    """What the gains are designed from, apart from the plant model."""

    preset: str = param('moderate', 'Q preset: moderate (eq. 7), aggressive (eq. 9) or '
                        'custom (q_diag)', choices=('moderate', 'aggressive', 'custom'))
    q_diag: list[float] = param([], 'custom Q diagonal, one weight per augmented state '
                                '[x_a, x_n..x_1, int x_1]')
    r: float = param(1.0, 'weight R on the motor speed command', lo=0.0, lo_open=True, hi=1e9)
    design_units: str = param('paper', 'units Q weights the states in: paper (deg, kN*m, '
                              'mm) or si (rad, N*m, m)', choices=tuple(DESIGN_UNITS))
    moment_gain_nm_per_m: float = param(RIG.moment_gain_nm_per_m, 'actuator anti-roll moment '
                                        'per m of piston travel (default: the rig file)',
                                        lo=0.0, lo_open=True, hi=1e7)
    lead_m_per_rev: float = param(RIG.lead_m_per_rev, 'ball-screw lead (default: the rig '
                                  'file)', lo=0.0,
                                  lo_open=True, hi=0.1)

    def check(self) -> None:
        if self.preset == 'custom':
            if not self.q_diag:
                raise ConfigError('preset custom needs q_diag')
            if any(q < 0.0 for q in self.q_diag):
                raise ConfigError(f'q_diag={self.q_diag}: weights must be >= 0')


@dataclass(frozen=True)
class AugmentedModel:
    """``z' = A z + B u + E d``, ``phi = C z`` in design units; ``S`` maps SI z to design z."""

    A: FloatArray
    B: FloatArray
    E: FloatArray
    C: FloatArray
    S: FloatArray
    state_names: tuple[str, ...]
    units: str


@dataclass(frozen=True)
class LqrDesign:
    """Gains (design units and SI), the weights, and the closed loop's poles (rad/s)."""

    K: FloatArray          # (n+2,), u = -K z in design units
    K_si: FloatArray       # (n+2,), u [rad/s] = -K_si z_si
    Q: FloatArray          # (n+2, n+2)
    R: float
    model: AugmentedModel
    poles: NDArray[np.complex128]
    preset: str

    def disturbance_to_roll(self) -> TransferFunction:
        """Closed loop (state feedback) d -> phi in SI (rad per N·m)."""
        m = self.model
        s_inv = np.linalg.inv(m.S)
        a = s_inv @ (m.A - m.B @ self.K[None, :]) @ m.S
        e = s_inv @ m.E * DESIGN_UNITS[m.units][2]
        c = m.C @ m.S
        num, den = scipy.signal.ss2tf(a, e, c, np.zeros((1, 1)))
        return TransferFunction.from_coefficients(_clean(num[0]), den)


def _clean(num: FloatArray) -> FloatArray:
    """Zero the numerator coefficients that are round-off of exact zeros, strip leading ones.

    ss2tf leaves about 1e-14 of the largest coefficient where the integral of roll puts an
    exact zero at s = 0 (and where the numerator order drops).
    """
    num = np.asarray(num, dtype=float).copy()
    scale = np.max(np.abs(num)) if num.size else 0.0
    num[np.abs(num) < 1e-9 * scale] = 0.0
    keep = np.flatnonzero(num)
    return num[keep[0]:] if keep.size else num


def augmented_model(plant_si: TransferFunction, params: LqrDesignParams) -> AugmentedModel:
    """The augmented model of the module docstring, in ``params.design_units``."""
    p = observability_form(plant_si)
    n = p.n_states
    if abs(p.D[0, 0]) > 0.0:
        raise ModelError('LQR design needs a strictly proper plant (no direct feed-through)')
    g = params.moment_gain_nm_per_m
    km = params.lead_m_per_rev / (2.0 * math.pi)
    rev = list(range(n - 1, -1, -1))   # z index 1..n hold x_n..x_1
    A = np.zeros((n + 2, n + 2))
    B = np.zeros((n + 2, 1))
    E = np.zeros((n + 2, 1))
    B[0, 0] = km
    A[1:n + 1, 1:n + 1] = p.A[np.ix_(rev, rev)]
    A[1:n + 1, 0] = -g * p.B[rev, 0]
    E[1:n + 1, 0] = p.B[rev, 0]
    A[n + 1, n] = 1.0                   # d/dt int x_1 = x_1
    C = np.zeros((1, n + 2))
    C[0, n] = 1.0
    sx, sphi, sm = DESIGN_UNITS[params.design_units]
    S = np.diag([sx] + [sphi] * (n + 1))
    s_inv = np.linalg.inv(S)
    names = ('x_a',) + tuple(f'x{i + 1}' for i in rev) + ('int_x1',)
    return AugmentedModel(S @ A @ s_inv, S @ B, S @ E / sm, C @ s_inv, S, names,
                          params.design_units)


def q_matrix(params: LqrDesignParams, n_aug: int) -> FloatArray:
    """Q from the preset (generalised to order n: 1 on x_a and x_n..x_2) or q_diag."""
    if params.preset == 'custom':
        if len(params.q_diag) != n_aug:
            raise ConfigError(f'q_diag has {len(params.q_diag)} weights; the augmented model '
                              f'has {n_aug} states')
        return np.diag(params.q_diag)
    qa, _, qphi, qint = PRESETS[params.preset]
    return np.diag([qa] + [1.0] * (n_aug - 3) + [qphi, qint])


def lqr_gain(A: FloatArray, B: FloatArray, Q: FloatArray,
             R: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Continuous-time LQR: ``K = R^-1 B^T P`` with P the stabilising CARE solution.

    Shapes: A (n, n), B (n, m), Q (n, n), R (m, m); returns K (m, n) and P (n, n).
    """
    try:
        P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ModelError(f'Riccati equation has no stabilising solution: {exc}') from None
    return np.linalg.solve(R, B.T @ P), P


def design_lqr(plant_si: TransferFunction, params: LqrDesignParams) -> LqrDesign:
    """Solve the CARE for the augmented model; refuse unstable plants (ModelError), and
    uncontrollable or unstable results."""
    plant_si.require_stable('LQR design')
    model = augmented_model(plant_si, params)
    n_aug = model.A.shape[0]
    ctrb = np.hstack([np.linalg.matrix_power(model.A, k) @ model.B for k in range(n_aug)])
    sv = np.linalg.svd(ctrb, compute_uv=False)
    if sv[-1] < 1e-12 * sv[0]:
        raise ModelError('the augmented model is not controllable (a plant zero at s = 0 '
                         'cancels the roll integral?)')
    Q = q_matrix(params, n_aug)
    K2, _ = lqr_gain(model.A, model.B, Q, np.array([[params.r]]))
    K = K2.ravel()
    poles = np.linalg.eigvals(model.A - model.B @ K[None, :]).astype(np.complex128)
    if not np.all(poles.real < 0.0):
        raise ModelError(f'closed loop not stable: poles {np.round(poles, 3).tolist()}')
    return LqrDesign(K, K @ model.S, Q, float(params.r), model, poles, params.preset)


@dataclass(frozen=True)
class LqgLoop:
    """The full LQG loop (plant, actuator, Kalman filter, LQR) as one state space, SI.

    State: [x_a, x_p (n), xhat_p (n), dhat (if estimated), int xhat_1]; input d (N·m);
    output: true roll (rad). ``A`` (N, N), ``E`` (N, 1), ``C`` (1, N).
    """

    A: FloatArray
    E: FloatArray
    C: FloatArray
    L: FloatArray
    poles: NDArray[np.complex128]

    def disturbance_to_roll(self) -> TransferFunction:
        """Predicted closed loop d -> roll (rad per N·m)."""
        num, den = scipy.signal.ss2tf(self.A, self.E, self.C, np.zeros((1, 1)))
        return TransferFunction.from_coefficients(_clean(num[0]), den)


def lqg_loop(design: LqrDesign, plant_si: TransferFunction, params: LqrDesignParams,
             Qc: FloatArray, r_c: float, estimate_disturbance: bool) -> LqgLoop:
    """Close the loop through a steady-state continuous Kalman filter.

    The filter's model: x_p' = A_p x_p + B_p (d - g x_a) with, if ``estimate_disturbance``,
    d a random walk; ``Qc`` its continuous process noise (n or n+1 square), ``r_c`` the
    continuous-equivalent measurement noise density (sigma^2 * sample period, rad^2 s).
    L = P C^T / r_c from the filter CARE. The controller integrates the estimated roll.
    """
    p = observability_form(plant_si)
    n = p.n_states
    ne = n + 1 if estimate_disturbance else n
    Ae = np.zeros((ne, ne))
    Ae[:n, :n] = p.A
    if estimate_disturbance:
        Ae[:n, n] = p.B[:, 0]
    Ce = np.zeros((1, ne))
    Ce[0, 0] = 1.0
    if Qc.shape != (ne, ne):
        raise ConfigError(f'Qc must be {ne}x{ne}, got {Qc.shape}')
    Pf = scipy.linalg.solve_continuous_are(Ae.T, Ce.T, Qc, np.array([[r_c]]))
    L = (Pf @ Ce.T / r_c)[:, 0]
    g = params.moment_gain_nm_per_m
    km = params.lead_m_per_rev / (2.0 * math.pi)
    K = design.K_si
    N = 1 + n + ne + 1
    ia, ip, ie, ii = 0, slice(1, 1 + n), slice(1 + n, 1 + n + ne), N - 1
    A = np.zeros((N, N))
    E = np.zeros((N, 1))
    # u = -(K0 x_a + K[1:n+1] . reversed(xhat_p) + K[-1] int)
    ku = np.zeros(N)
    ku[ia] = K[0]
    ku[1 + n:1 + n + n] = K[1:n + 1][::-1]
    ku[ii] = K[-1]
    A[ia, :] = -km * ku
    A[ip, ip] = p.A
    A[ip, ia] = -g * p.B[:, 0]
    E[ip, 0] = p.B[:, 0]
    Be = np.zeros(ne)
    Be[:n] = p.B[:, 0]
    A[ie, ie] = Ae - np.outer(L, Ce[0])
    A[ie, ia] += -g * Be
    A[ie, 1] += L                       # the measurement is the true roll x_1
    A[ii, 1 + n] = 1.0                  # d/dt int = xhat_1
    C = np.zeros((1, N))
    C[0, 1] = 1.0
    poles = np.linalg.eigvals(A).astype(np.complex128)
    return LqgLoop(A, E, C, L, poles)
