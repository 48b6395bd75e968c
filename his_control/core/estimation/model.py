"""The roll filter's linear model: the identified plant with the disturbance state, discretised.

Plant (the model file, SI: rad per N·m), realised in observability form (``lti``), x1 = roll::

    x_p' = A_p x_p + B_p w,      roll = C_p x_p + D_p w,      w = d - g x_a   (N·m)

``g x_a`` is the HIS actuator's anti-roll moment (piston position x_a in m from
``actuator/state`` times ``moment_gain_nm_per_m``): known, it drives the prediction. ``d`` is
the roll actuator's moment (the disturbance, unknown). With ``estimate_disturbance`` it is an
augmented random-walk state, ``d' = n_d``; the filter state is then ``x = [x_p (n), d]``::

    x' = A x + B u + noise,   A = [[A_p, B_p], [0, 0]],   B = [[B_p], [0]],   u = -g x_a
    z  = H x + D_p u + v,     H = [C_p, D_p],             v ~ N(0, R), R = sigma_z^2

Process noise, continuous: a white roll moment through B_p with spectral density
``q_w = process_noise_nm_sqrt_s^2`` ((N·m)^2 s), and the random walk of d with intensity
``q_d = disturbance_random_walk_nm_per_sqrt_s^2`` ((N·m)^2 / s)::

    Q_c = [[B_p q_w B_p^T, 0], [0, q_d]]

Discretisation is exact for each step's dt: ``Phi, Gamma = zoh(A, B, dt)`` and
``Q_d = int_0^dt e^{A s} Q_c e^{A^T s} ds`` (``van_loan_q``, with scaling and squaring so a
long dt cannot overflow).
"""
from __future__ import annotations

from collections import OrderedDict

import numpy as np
from numpy.typing import NDArray

from his_control.core.units import NS
from his_control.core.estimation.params import RollEstimatorParams
from his_control.core.lti import TransferFunction, observability_form, van_loan_q, zoh

FloatArray = NDArray[np.float64]


class FilterModel:
    """The model above for one plant and parameter set: matrices, noises, initial covariance.

    ``discretise`` caches the last 64 step lengths; ``set_params`` drops the cache when a
    process noise changed.
    """

    def __init__(self, params: RollEstimatorParams, plant_si: TransferFunction) -> None:
        plant_si.require_stable('roll estimator')
        ss = observability_form(plant_si)
        n_p = ss.n_states
        aug = params.estimate_disturbance
        n = n_p + (1 if aug else 0)
        self.n_plant = n_p
        self.n_x = n
        self.state_names = tuple(f'x{i + 1}' for i in range(n_p)) + (('d',) if aug else ())
        self.A = np.zeros((n, n))
        self.A[:n_p, :n_p] = ss.A
        self.B = np.zeros((n, 1))
        self.B[:n_p, 0] = ss.B[:, 0]
        if aug:
            self.A[:n_p, n_p] = ss.B[:, 0]
        self.H = np.zeros((1, n))
        self.H[0, :n_p] = ss.C[0]
        self.D = float(ss.D[0, 0])
        if aug:
            self.H[0, n_p] = self.D
        # Roll rate = C_p (A_p x_p + B_p w), with w = d + u: exact when D_p = 0 (else the
        # unknown D_p w' is missing).
        ca = (ss.C @ ss.A)[0]
        cb = float((ss.C @ ss.B)[0, 0])
        self._rate_row = np.zeros(n)
        self._rate_row[:n_p] = ca
        if aug:
            self._rate_row[n_p] = cb
        self._rate_u = cb
        self.params = params
        self._cache: OrderedDict[int, tuple[FloatArray, FloatArray, FloatArray]] = OrderedDict()

    def Qc(self) -> FloatArray:
        """Continuous process noise spectral density (module docstring), shape (n_x, n_x)."""
        p = self.params
        q = np.zeros((self.n_x, self.n_x))
        bp = self.B[:self.n_plant, 0]
        q[:self.n_plant, :self.n_plant] = np.outer(bp, bp) * p.process_noise_nm_sqrt_s ** 2
        if p.estimate_disturbance:
            q[self.n_plant, self.n_plant] = p.disturbance_random_walk_nm_per_sqrt_s ** 2
        return q

    @property
    def R(self) -> FloatArray:
        """Measurement noise covariance (rad^2), shape (1, 1)."""
        return np.array([[self.params.measurement_noise_rad ** 2]])

    def discretise(self, dt_ns: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Phi (n_x, n_x), Gamma (n_x, 1), Q_d (n_x, n_x) for a step of ``dt_ns``; cached."""
        hit = self._cache.get(dt_ns)
        if hit is not None:
            self._cache.move_to_end(dt_ns)
            return hit
        dt = dt_ns / NS
        phi, gam = zoh(self.A, self.B, dt)
        out = (phi, gam, van_loan_q(self.A, self.Qc(), dt))
        self._cache[dt_ns] = out
        if len(self._cache) > 64:
            self._cache.popitem(last=False)
        return out

    def jump_covariance(self) -> FloatArray:
        """Added to P at a jump's onset: ``sigma_J^2`` on d (zero without d), (n_x, n_x)."""
        out = np.zeros((self.n_x, self.n_x))
        if self.params.estimate_disturbance:
            out[self.n_plant, self.n_plant] = self.params.initial_disturbance_sigma_nm ** 2
        return out

    def initial_covariance(self) -> FloatArray:
        """P0: diagonal of the initial sigmas (x1, then x2..xn, then d), shape (n_x, n_x)."""
        p = self.params
        s = np.full(self.n_x, p.initial_rate_sigma_rad_s)
        s[0] = p.initial_roll_sigma_rad
        if p.estimate_disturbance:
            s[self.n_plant] = p.initial_disturbance_sigma_nm
        return np.diag(s ** 2)

    def set_params(self, params: RollEstimatorParams) -> None:
        """Take new parameters; the discretisations are dropped when a process noise changed."""
        noise_changed = (params.process_noise_nm_sqrt_s != self.params.process_noise_nm_sqrt_s
                         or params.disturbance_random_walk_nm_per_sqrt_s !=
                         self.params.disturbance_random_walk_nm_per_sqrt_s)
        self.params = params
        if noise_changed:
            self._cache.clear()
