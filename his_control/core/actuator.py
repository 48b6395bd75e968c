"""The HIS actuator and circuits: their parameters and the linear rig the design works on.

The actuator chain on a plant from net roll moment to roll (SI)::

    x_p' = A_p x_p + B_p w,        phi = C_p x_p + D_p w     (the plant)
    w    = d - g x_a                                          (net roll moment, N·m)
    w_m' = (u - w_m) / tau                                    (motor speed loop, rad/s)
    x_a' = (lead / 2 pi) w_m                                  (ball screw, m)

``d`` is the roll actuator's moment (the disturbance), ``g x_a`` the anti-roll moment of the
HIS actuator: a positive piston travel opposes a positive roll. Circuit pressures:
``p1,2 = p0 +/- dp/2`` with ``dp = k_roll phi + g x_a / c_m``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from his_control.core.lti import StateSpace, TransferFunction, observability_form
from his_control.core.params import Params, param
from his_control.core.rig_description import RigDescription

#: the rig description's defaults (config/rig.yaml states the rig's own values)
RIG = RigDescription()


@dataclass(frozen=True)
class ActuatorParams(Params):
    """The HIS actuator chain. Interpretation: the paper gives no values (DESIGN.md 3)."""

    speed_time_constant_s: float = param(0.01, 'motor speed loop, first-order time constant',
                                         lo=1e-4, hi=1.0)
    max_speed_rad_s: float = param(RIG.max_speed_rad_s, 'motor speed limit (314 rad/s = '
                                   '3000 rpm)',
                                   lo=0.0, lo_open=True, hi=5000.0)
    lead_m_per_rev: float = param(RIG.lead_m_per_rev, 'ball-screw lead: piston travel per '
                                  'motor turn',
                                  lo=0.0, lo_open=True, hi=0.1)
    travel_limit_m: float = param(RIG.travel_limit_m, 'piston end stops, either side of '
                                  'centre',
                                  lo=0.0, lo_open=True, hi=1.0)
    moment_gain_nm_per_m: float = param(RIG.moment_gain_nm_per_m, 'anti-roll moment per metre '
                                        'of piston travel',
                                        lo=0.0, lo_open=True, hi=1e7)
    command_timeout_s: float = param(0.1, 'a speed command older than this is stale: the '
                                     'motor is commanded to stop', lo=1e-3, hi=10.0)


@dataclass(frozen=True)
class CircuitParams(Params):
    """HIS circuit pressures P1, P2 (interpretation: plausible bench values)."""

    precharge_pa: float = param(2.0e5, 'static pressure of both circuits', lo=0.0, hi=5e7)
    roll_pressure_pa_per_rad: float = param(5.9e5, 'passive pressure difference per rad '
                                            'of roll', lo=0.0, hi=1e9)
    moment_per_pressure_m3: float = param(8.0e-4, 'anti-roll moment per Pa of pressure '
                                          'difference (area x arm)', lo=1e-9, lo_open=True,
                                          hi=10.0)


def rig_state_space(plant_si: TransferFunction, act: ActuatorParams) -> StateSpace:
    """The linear rig of a transfer function plant (observability form), see augment_plant."""
    return augment_plant(observability_form(plant_si), act)


def augment_plant(p: StateSpace, act: ActuatorParams) -> StateSpace:
    """The linear rig: states [x_p (n), motor speed, piston], inputs [d, u], output roll.

    ``p``: any SISO plant (A_p (n, n), B_p (n, 1), C_p (1, n), D_p (1, 1)) from the net moment
    ``w = d - g x_a`` (N·m) to roll (rad); the actuator adds ``w_m' = (u - w_m)/tau`` and
    ``x_a' = lead/(2 pi) w_m``. Returned shapes (n+2, n+2), (n+2, 2), (1, n+2), (1, 2).
    """
    n = p.n_states
    g = act.moment_gain_nm_per_m
    A = np.zeros((n + 2, n + 2))
    B = np.zeros((n + 2, 2))
    A[:n, :n] = p.A
    A[:n, n + 1] = -g * p.B[:, 0]
    B[:n, 0] = p.B[:, 0]
    A[n, n] = -1.0 / act.speed_time_constant_s
    B[n, 1] = 1.0 / act.speed_time_constant_s
    A[n + 1, n] = act.lead_m_per_rev / (2.0 * math.pi)
    C = np.zeros((1, n + 2))
    C[0, :n] = p.C[0]
    C[0, n + 1] = -g * p.D[0, 0]
    D = np.array([[p.D[0, 0], 0.0]])
    return StateSpace(A, B, C, D)
