"""The roll-plane half-car of the paper's equations 1-5: a physical second plant for the rig.

Coordinates (Table 1): ``q = [x1, x2, x3, x4]`` (m): left and right wheel (unsprung frame)
vertical displacement, body vertical displacement at the left and right lever arm ``a``; the
state is ``x = [q, q']`` (8 states). A positive roll lifts the left side::

    z = (x3 + x4) / 2          (body heave, m)
    phi = (x3 - x4) / (2 a)    (body roll, rad, small angle)

Energies (``m_s`` sprung mass, ``I`` roll inertia about the roll centre, ``m_u`` unsprung
mass per side, ``k_t``/``c_t`` tyre, ``k_s``/``c_s`` suspension spring and damper per side,
``k_h = K_his / (4 a^2)``, ``c_h = C_his / (4 a^2)`` the passive HIS acting on the relative
roll ``v . q = (x3 - x1) - (x4 - x2)`` with ``v = [-1, 1, 1, -1]``)::

    T = m_s z'^2 / 2 + I phi'^2 / 2 + m_u (x1'^2 + x2'^2) / 2
    V = k_t (x1^2 + x2^2) / 2 + k_s ((x3 - x1)^2 + (x4 - x2)^2) / 2 + k_h (v . q)^2 / 2

Lagrange gives ``M q'' + D q' + K q = F u`` (the paper's M^, D^, K^ of eq. 3), so (eq. 1-4)::

    A = [[0, I], [-M^-1 K, -M^-1 D]],   B = [[0], [M^-1 F]]

Inputs ``u = [w1, w2, M_r, M_a]``: road displacements (m; the stiffness term ``k_t w`` only,
the road velocity term ``c_t w'`` is not an input of eq. 1; both are zero on the rig), the
roll moment on the body against the roll-centre bearing (N·m, the roll actuator, the paper's
``f_r`` times its arm) and the HIS actuator's anti-roll moment (N·m, ``g dx_a``), which acts
between body and wheels. Output: the roll angle ``phi`` (rad). Eq. 5's roll row prints
``1/(2 W_t)`` for both body coordinates; the roll is their *difference* over the track.

For the rig (:mod:`his_control.sim.rig`) the plant is the single-input model from the net
moment on the body ``w = d - g x_a`` (N·m) to ``phi`` (rad), input column ``F[:, 2]``: the
actuator's moment enters where the disturbance does, as for the transfer-function plant
(*interpretation*: on the real rig the HIS reacts on the wheel frames; column 4 keeps that
path for analysis, it differs from column 3 only near the wheel-hop mode).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from his_control.core.lti import FloatArray, StateSpace
from his_control.core.params import Params, param

#: Relative-roll direction of the HIS: ``(x3 - x1) - (x4 - x2) = V_HIS . q``.
V_HIS = np.array([-1.0, 1.0, 1.0, -1.0])


@dataclass(frozen=True)
class HalfCarParams(Params):
    """Physical parameters of the bench half-car (interpretation: plausible bench values).

    Chosen so the roll mode is T0's (2.11 Hz, damping 0.058) and the static roll gain T0's
    (60.2 deg per kN·m = 1.050e-3 rad/(N·m), 952 N·m/rad): roll stiffness of springs + HIS
    in series with the tyres, ``1/K = 1/(2 a^2 k_s + K_his) + 1/(2 a^2 k_t)`` = 952 N·m/rad,
    roll inertia ``I`` = 5.4 kg·m^2 (DESIGN.md section 1). The wheel-hop modes (unsprung
    frames on their tyres) are at 14.7 and 14.8 Hz, above the FVI band; the body heave
    mode (1.31 Hz) is not excited by a roll moment.
    """

    half_track_m: float = param(0.5, 'lever arm a: half the track, roll centre to each '
                                'spring and LVDT', lo=0.0, lo_open=True, hi=5.0)
    sprung_mass_kg: float = param(40.0, 'body: frame and mass blocks', lo=0.0, lo_open=True,
                                  hi=1e5)
    roll_inertia_kg_m2: float = param(5.39, 'body roll inertia about the roll centre',
                                      lo=0.0, lo_open=True, hi=1e5)
    unsprung_mass_kg: float = param(6.0, 'each side: wheel (minor frame)', lo=0.0,
                                    lo_open=True, hi=1e4)
    tyre_stiffness_n_per_m: float = param(50000.0, 'each side: tyre (wheel-frame support)',
                                          lo=0.0, lo_open=True, hi=1e9)
    tyre_damping_n_s_per_m: float = param(50.0, 'each side: tyre damping', lo=0.0, hi=1e7)
    spring_stiffness_n_per_m: float = param(1400.0, 'each side: suspension spring',
                                            lo=0.0, lo_open=True, hi=1e9)
    damper_n_s_per_m: float = param(8.0, 'each side: suspension damper', lo=0.0, hi=1e7)
    his_roll_stiffness_nm_per_rad: float = param(290.0, 'passive HIS: roll stiffness of the '
                                                 'interconnected circuits', lo=0.0, hi=1e9)
    his_roll_damping_nm_s_per_rad: float = param(5.0, 'passive HIS: roll damping of its '
                                                 'valves and pipes', lo=0.0, hi=1e7)


def mass_matrix(p: HalfCarParams) -> FloatArray:
    """M^ (4, 4), kg: ``m_s z'^2/2 + I phi'^2/2`` in ``x3, x4``, and the two wheel masses.

    Body block: ``[[m_s/4 + I/(4a^2), m_s/4 - I/(4a^2)], [same, m_s/4 + I/(4a^2)]]``.
    """
    a2 = 4.0 * p.half_track_m ** 2
    heave, roll = p.sprung_mass_kg / 4.0, p.roll_inertia_kg_m2 / a2
    M = np.zeros((4, 4))
    M[0, 0] = M[1, 1] = p.unsprung_mass_kg
    M[2, 2] = M[3, 3] = heave + roll
    M[2, 3] = M[3, 2] = heave - roll
    return M


def _coupling(tyre: float, spring: float, his_roll: float, a: float) -> FloatArray:
    """Stiffness or damping matrix (4, 4): tyres, the suspension pairs, the HIS roll term."""
    K = np.zeros((4, 4))
    K[0, 0] = K[1, 1] = tyre
    for w, b in ((0, 2), (1, 3)):   # spring between wheel w and body point b
        K[w, w] += spring
        K[b, b] += spring
        K[w, b] -= spring
        K[b, w] -= spring
    return K + his_roll / (4.0 * a * a) * np.outer(V_HIS, V_HIS)


def stiffness_matrix(p: HalfCarParams) -> FloatArray:
    """K^ (4, 4), N/m: ``k_t`` on the wheels, ``k_s`` wheel-body, ``k_h v v^T`` (HIS)."""
    return _coupling(p.tyre_stiffness_n_per_m, p.spring_stiffness_n_per_m,
                     p.his_roll_stiffness_nm_per_rad, p.half_track_m)


def damping_matrix(p: HalfCarParams) -> FloatArray:
    """D^ (4, 4), N·s/m: ``c_t`` on the wheels, ``c_s`` wheel-body, ``c_h v v^T`` (HIS)."""
    return _coupling(p.tyre_damping_n_s_per_m, p.damper_n_s_per_m,
                     p.his_roll_damping_nm_s_per_rad, p.half_track_m)


def input_matrix(p: HalfCarParams) -> FloatArray:
    """F (4, 4): generalised forces of ``u = [w1, w2, M_r, M_a]`` on ``q``.

    ``k_t w`` on the wheels; the roll moment ``M_r`` as ``+-M_r/(2a)`` on ``x3, x4``
    (virtual work ``M_r dphi``); the HIS moment ``M_a`` as ``-M_a/(2a) v`` (opposing roll of
    the body, reacting on the wheels).
    """
    a = p.half_track_m
    F = np.zeros((4, 4))
    F[0, 0] = F[1, 1] = p.tyre_stiffness_n_per_m
    F[2, 2], F[3, 2] = 1.0 / (2.0 * a), -1.0 / (2.0 * a)
    F[:, 3] = -V_HIS / (2.0 * a)
    return F


def roll_row(p: HalfCarParams) -> FloatArray:
    """C (1, 8): ``phi = (x3 - x4) / (2a)``, rad."""
    C = np.zeros((1, 8))
    C[0, 2], C[0, 3] = 1.0 / (2.0 * p.half_track_m), -1.0 / (2.0 * p.half_track_m)
    return C


def state_space(p: HalfCarParams) -> StateSpace:
    """Eq. 1-4: all four inputs ``[w1, w2, M_r, M_a]`` (m, m, N·m, N·m), output roll (rad)."""
    M, K, D = mass_matrix(p), stiffness_matrix(p), damping_matrix(p)
    Minv = np.linalg.inv(M)
    A = np.zeros((8, 8))
    A[:4, 4:] = np.eye(4)
    A[4:, :4] = -Minv @ K
    A[4:, 4:] = -Minv @ D
    B = np.zeros((8, 4))
    B[4:, :] = Minv @ input_matrix(p)
    return StateSpace(A, B, roll_row(p), np.zeros((1, 4)))


def roll_moment_plant(p: HalfCarParams) -> StateSpace:
    """The rig's plant: net body moment ``w`` (N·m) -> roll (rad); shapes (8,8),(8,1),(1,8)."""
    full = state_space(p)
    return StateSpace(full.A, full.B[:, 2:3].copy(), full.C, np.zeros((1, 1)))


def roll_stiffness_nm_per_rad(p: HalfCarParams) -> float:
    """Static roll stiffness (N·m/rad): springs + HIS in series with the tyres.

    ``1/K = 1/(2 a^2 k_s + K_his) + 1/(2 a^2 k_t)``; the static roll gain is ``1/K``.
    """
    a2 = p.half_track_m ** 2
    susp = 2.0 * a2 * p.spring_stiffness_n_per_m + p.his_roll_stiffness_nm_per_rad
    tyre = 2.0 * a2 * p.tyre_stiffness_n_per_m
    return 1.0 / (1.0 / susp + 1.0 / tyre)


def release_state(p: HalfCarParams, roll_rad: float) -> FloatArray:
    """State (8,) of the body held at ``roll_rad`` (x3 = a phi, x4 = -a phi), at rest.

    The wheels sit in their static equilibrium under the held body:
    ``K_ww q_w = -K_wb q_b`` (the crane holds the body, the tyres and springs carry the wheels).
    """
    K = stiffness_matrix(p)
    qb = np.array([p.half_track_m, -p.half_track_m]) * roll_rad
    qw = np.linalg.solve(K[:2, :2], -K[:2, 2:] @ qb)
    x = np.zeros(8)
    x[:2], x[2:4] = qw, qb
    return x


def modes(A: FloatArray) -> list[tuple[float, float]]:
    """Natural frequency (Hz) and damping of each complex pair of ``A``, lowest first."""
    out = []
    for lam in np.linalg.eigvals(A):
        if lam.imag > 0.0:
            wn = abs(lam)
            out.append((wn / (2.0 * math.pi), -lam.real / wn))
    return sorted(out)
