"""The roll filter: predict on the model, gate, fuse, test for jumps of d, reset when lost.

Predict rate: the filter runs one predict and one update per measurement, with dt the real time
since the previous one. Predictions over longer spans (gaps) are made in sub-steps no longer
than ``1 / predict_rate_hz``, each with its own piston input. The known input of a step is
held at its mean over the step (the trapezoid of the piston positions at the step's ends),
which the exact ZOH then integrates. While measurements are missing,
:meth:`RollKalmanFilter.predict_only` gives predictions from the last posterior (the node calls
it at ``predict_rate_hz``); they never change what the next measurement is fused with.

Gate: a measurement with ``NIS = y^2 / S > gate_sigma^2`` is counted and not used.

Jumps (the test: ``jumps``): at a jump the filter goes back to its posterior at the onset,
widens d by ``sigma_J^2`` and fuses every measurement since again, gated: the fit starts where
the step did, however many samples the window holds, and a spike inside stays rejected. The
hypotheses are then built again from the measurements after the onset, so a later jump can
refine this one. Windows and times are in seconds and the test in likelihoods, so it behaves
alike at any sample rate. Jumps need the disturbance state (``estimate_disturbance``);
``jump_window_s: 0`` turns them off.

Lasting disagreement: when every measurement has been rejected for ``outlier_timeout_s``
since the last accepted one (and at least two in a row), the filter restarts from the
measurements.

Resets (state and covariance to the initial ones, counted by reason): a stamp before the last
measurement (a looping bag), a measurement after more than ``invalid_timeout_s`` without one, a
lasting disagreement, a non-finite number. Valid: ``warmup_updates`` accepted measurements since
the last reset and the newest no older than ``invalid_timeout_s``. No output holds a non-finite
number: the filter resets and flags the output invalid instead.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

from his_control.core.units import NS
from his_control.core.errors import SampleError
from his_control.core.estimation.jumps import JumpBank, ResidualBounds
from his_control.core.estimation.model import FilterModel
from his_control.core.estimation.params import RollEstimatorParams, check_live_change
from his_control.core.estimation.piston import PistonTrack
from his_control.core.lti import TransferFunction

FloatArray = NDArray[np.float64]

RESET_REASONS = ('time_jump', 'stale', 'outliers', 'numeric')
_MAX_SUBSTEPS = 1000


@dataclass(frozen=True)
class RollEstimate:
    """One output of the filter; every number finite. SI units, time in ns.

    ``x`` (n_x,) the state [x1..xn, d?], ``P`` (n_x, n_x) its covariance. ``measured_roll_rad``
    is None for a prediction without a measurement; ``innovation_rad`` and ``nis`` are then 0.
    ``accepted`` is False for a gated-out measurement (it was not used).
    """

    t_ns: int
    roll_rad: float
    roll_rate_rad_s: float
    disturbance_nm: float
    x: FloatArray
    P: FloatArray
    valid: bool
    predict_only: bool
    measured_roll_rad: float | None
    innovation_rad: float
    nis: float
    accepted: bool

    @property
    def sigma(self) -> FloatArray:
        """1-sigma of each state, sqrt of the covariance diagonal, shape (n_x,)."""
        return np.sqrt(np.maximum(np.diag(self.P), 0.0))


@dataclass
class FilterStats:
    """Counters since start (never reset, so rates can be taken from differences).

    ``jumps``: steps of d detected (each replayed from its onset); the replay re-counts the
    verdicts it changes in ``updates`` and ``outliers``.
    """

    updates: int = 0
    outliers: int = 0
    predictions: int = 0
    jumps: int = 0
    nis_sum: float = 0.0
    nis_count: int = 0
    resets: dict[str, int] = field(default_factory=lambda: {r: 0 for r in RESET_REASONS})

    @property
    def total_resets(self) -> int:
        """Resets for every reason."""
        return sum(self.resets.values())


@dataclass(frozen=True)
class _Fused:
    """One predict-gate-update: prior innovation ``y`` (rad), its variance ``s`` (rad^2),
    ``nis``, the verdict, the transition since the previous measurement ``phi`` (n_x, n_x)
    and the gain ``gain`` (n_x,) if the measurement was fused."""

    y: float
    s: float
    nis: float
    accepted: bool
    phi: FloatArray
    gain: FloatArray | None


@dataclass(frozen=True)
class _Measurement:
    """A measurement kept while it is in the jump window, with the filter after it.

    ``x`` (n_x, 1), ``P`` (n_x, n_x): the posterior (the prior if rejected); ``t_accepted_ns``
    and ``in_row``: the last accepted stamp and the rejections in a row at that point.
    """

    t_ns: int
    z_rad: float
    accepted: bool
    nis: float
    x: FloatArray
    P: FloatArray
    t_accepted_ns: int | None
    in_row: int


class RollKalmanFilter(FilterModel):
    """Kalman filter on the plant (``model``), on filterpy's ``KalmanFilter``.

    ``update(t_ns, z)`` predicts over the real time since the previous measurement and fuses
    the measured roll ``z`` (rad) unless the innovation gate refuses it.
    """

    def __init__(self, params: RollEstimatorParams, plant_si: TransferFunction) -> None:
        super().__init__(params, plant_si)
        self.piston = PistonTrack(params)
        self.stats = FilterStats()
        self.kf = KalmanFilter(dim_x=self.n_x, dim_z=1, dim_u=1)
        self._residual_bounds = ResidualBounds()
        # A jump is a unit step of d; without d there is no jump test (a zero direction).
        self._jump_direction = np.zeros(self.n_x)
        if params.estimate_disturbance:
            self._jump_direction[self.n_plant] = 1.0
        self._restart()

    def known_input_nm(self, t0_ns: int, t1_ns: int) -> float:
        """Mean known moment u = -g x_a over [t0, t1] (N·m): trapezoid of the piston ends."""
        xa = 0.5 * (self.piston.position_at(t0_ns) + self.piston.position_at(t1_ns))
        return -self.params.moment_gain_nm_per_m * xa

    def set_params(self, params: RollEstimatorParams) -> None:
        """Take a run-time change (ConfigError if a start-only parameter changed)."""
        check_live_change(self.params, params)
        super().set_params(params)
        self.piston.params = params

    # --- state -----------------------------------------------------------------------------
    def _restart(self) -> None:
        self.kf.x = np.zeros((self.n_x, 1))
        self.kf.P = self.initial_covariance()
        self._kf_t: int | None = None      # time of kf.x (ahead of _t_meas after predict_only)
        self._t_meas: int | None = None    # last measurement processed (the posterior's time)
        self._t_accepted: int | None = None
        self._post: tuple[FloatArray, FloatArray] | None = None
        self._accepted_since_reset = 0
        self._in_row = 0                   # measurements rejected since the last accepted one
        # The measurements of the jump window with their posteriors (the onsets a jump can
        # be replayed from), and the step hypotheses for them, row for row.
        self._window: deque[_Measurement] = deque()
        self.jump_bank = JumpBank(self._jump_direction, self.H)

    def reset(self, reason: str) -> None:
        """State and covariance back to the initial ones; counted under ``reason``."""
        self.stats.resets[reason] += 1
        self._restart()

    @property
    def last_measurement_ns(self) -> int | None:
        """Stamp of the last measurement processed (accepted or not)."""
        return self._t_meas

    def _predict_span(self, t0_ns: int, t1_ns: int) -> FloatArray:
        """Predict from t0 to t1 in whole sub-steps of 1 / predict_rate_hz, then the rest.

        Whole sub-steps hit the Phi/Gamma/Q cache, so a long gap costs one new
        discretisation, not one per sub-step. Returns the transition over the span, Phi
        (n_x, n_x), the product of the sub-steps' (for the jump signatures).
        """
        span = t1_ns - t0_ns
        step = max(1, int(round(NS / self.params.predict_rate_hz)))
        # Capped so a clock jump cannot stall the caller; past max_extrapolation_s without
        # actuator states the input is held anyway, which ZOH integrates exactly.
        if span > step * _MAX_SUBSTEPS:
            step = -(-span // _MAX_SUBSTEPS)
        total = np.eye(self.n_x)
        prev = t0_ns
        while prev < t1_ns:
            t = min(prev + step, t1_ns)
            phi, gam, q = self.discretise(t - prev)
            self.kf.predict(u=np.array([[self.known_input_nm(prev, t)]]), B=gam, F=phi, Q=q)
            total = phi @ total
            prev = t
        self.kf.P = 0.5 * (self.kf.P + self.kf.P.T)
        self._kf_t = t1_ns
        return total

    def _restore_posterior(self) -> None:
        if self._post is not None and self._kf_t != self._t_meas:
            self.kf.x = self._post[0].copy()
            self.kf.P = self._post[1].copy()
            self._kf_t = self._t_meas

    @property
    def jump_test_on(self) -> bool:
        """True when jumps of d are tested for (a disturbance state and a window)."""
        return self.params.estimate_disturbance and self.params.jump_window_s > 0.0

    def update(self, t_ns: int, z_rad: float) -> RollEstimate:
        """Predict to ``t_ns`` and fuse the measured roll ``z_rad``; the estimate at ``t_ns``.

        Gate: the measurement is used when ``NIS = y^2 / S <= gate_sigma^2`` (y the
        innovation, ``S = H P H^T + R``); a rejected one is counted and not used (the
        estimate is the prediction). Then the jump test (``jumps``): when it finds a
        step of d, the filter is replayed from its onset (:meth:`_replay_jump`). Rejections
        for ``outlier_timeout_s`` since the last accepted measurement restart the filter.
        """
        if not math.isfinite(z_rad):
            raise SampleError(f'non-finite roll measurement {z_rad}')
        p = self.params
        if self._t_meas is not None and t_ns < self._t_meas:
            self.reset('time_jump')
        elif self._t_accepted is not None and \
                t_ns - self._t_accepted > p.invalid_timeout_s * NS:
            self.reset('stale')
        self._restore_posterior()
        step = self._fuse(t_ns, z_rad, gate=self._t_meas is not None)
        self._tally(t_ns, step.accepted, step.nis)
        self._remember(t_ns, z_rad, step)
        y, nis, accepted = step.y, step.nis, step.accepted
        onset = self._jump_onset()
        if onset is not None:
            y, nis, accepted = self._replay_jump(onset)
        if not accepted and self._in_row >= 2 and self._t_accepted is not None and \
                t_ns - self._t_accepted >= p.outlier_timeout_s * NS:
            # Lock-out: the model and the sensors disagree for good; start again from them.
            self.reset('outliers')
            step = self._fuse(t_ns, z_rad, gate=False)
            self._tally(t_ns, True, step.nis)
            self._remember(t_ns, z_rad, step)
            y, nis, accepted = step.y, step.nis, step.accepted
        self._t_meas = t_ns
        self._post = (self.kf.x.copy(), self.kf.P.copy())
        return self._estimate(t_ns, False, z_rad, y, nis, accepted)

    def _fuse(self, t_ns: int, z_rad: float, gate: bool) -> _Fused:
        """Predict from the filter's time to ``t_ns``, gate, update (no bookkeeping)."""
        phi = np.eye(self.n_x)
        if self._kf_t is not None and t_ns > self._kf_t:
            phi = self._predict_span(self._kf_t, t_ns)
        self._kf_t = t_ns
        z_eff = z_rad - self.D * (-self.params.moment_gain_nm_per_m *
                                  self.piston.position_at(t_ns))
        y, s = self._innovation(z_eff)
        nis = y * y / s if s > 0.0 else math.inf
        if gate and not nis <= self.params.gate_sigma ** 2:
            return _Fused(y, s, nis, False, phi, None)
        self.kf.update(np.array([[z_eff]]), R=self.R, H=self.H)
        self.kf.P = 0.5 * (self.kf.P + self.kf.P.T)
        return _Fused(y, s, nis, True, phi, np.array(self.kf.K[:, 0], dtype=float))

    def _tally(self, t_ns: int, accepted: bool, nis: float, sign: int = 1) -> None:
        """Count a measurement's verdict (``sign`` -1: take back a verdict a replay changes)."""
        if accepted:
            self._accepted_since_reset += sign
            self.stats.updates += sign
            if math.isfinite(nis):
                self.stats.nis_sum += sign * nis
                self.stats.nis_count += sign
        else:
            self.stats.outliers += sign
        if sign > 0:
            self._in_row = 0 if accepted else self._in_row + 1
            if accepted:
                self._t_accepted = t_ns

    def _remember(self, t_ns: int, z_rad: float, step: _Fused) -> None:
        """Keep the measurement for the jump window; update the step hypotheses with it."""
        if not self.jump_test_on:
            if self._window:
                self._window.clear()
                self.jump_bank.clear()
            return
        if math.isfinite(step.y) and math.isfinite(step.s) and step.s > 0.0:
            excess = 0.0 if step.accepted else \
                max(step.nis - self.params.jump_outlier_sigma ** 2, 0.0)
            self.jump_bank.observe(step.phi, step.y, step.s, step.gain, excess)
        else:
            self._window.clear()
            self.jump_bank.clear()
        self._window.append(_Measurement(t_ns, z_rad, step.accepted, step.nis,
                                         self.kf.x.copy(), self.kf.P.copy(),
                                         self._t_accepted, self._in_row))
        self.jump_bank.add_onset(t_ns)
        horizon = t_ns - int(round(self.params.jump_window_s * NS))
        old = 0
        while old < len(self._window) - 1 and self._window[old].t_ns < horizon:
            old += 1
        for _ in range(old):
            self._window.popleft()
        self.jump_bank.drop_oldest(old)

    def _jump_onset(self) -> int | None:
        """Index in the window of the onset of a detected jump of d, or None."""
        if not self.jump_test_on or len(self._window) < 3:
            return None
        p = self.params
        latest = self._window[-1].t_ns - int(round(p.jump_confirm_s * NS))
        return self.jump_bank.detect(p.initial_disturbance_sigma_nm, p.jump_sigma ** 2, latest,
                                     lambda dof: self._residual_bounds(p.gate_sigma, dof))

    def _replay_jump(self, onset: int) -> tuple[float, float, bool]:
        """Back to the posterior at the onset, d widened, fuse every measurement since again.

        The step began before it was found, and the filter has absorbed its first samples the
        wrong way (for a non-minimum-phase plant such as T0, zero at +109 rad/s, a step of d
        first rolls the rig the other way). Restarting from the onset with d widened
        (:meth:`jump_covariance`) fits the step from its start. The replay is gated, so a
        spike inside the window stays rejected; verdicts it changes are re-counted.
        Returns (innovation, NIS, accepted) of the newest measurement.
        """
        window = list(self._window)
        start = window[onset]
        self.kf.x = start.x.copy()
        self.kf.P = start.P + self.jump_covariance()
        self._kf_t = start.t_ns
        self._t_accepted, self._in_row = start.t_accepted_ns, start.in_row
        self.stats.jumps += 1
        # The hypotheses before were relative to the filter before the jump: they are built
        # again for the onsets after this one, relative to the filter replayed.
        self._window.clear()
        self.jump_bank.clear()
        result = (0.0, 0.0, False)     # not used: a detected onset has two measurements since
        for m in window[onset + 1:]:
            step = self._fuse(m.t_ns, m.z_rad, gate=True)
            self._tally(m.t_ns, m.accepted, m.nis, sign=-1)
            self._tally(m.t_ns, step.accepted, step.nis)
            self._remember(m.t_ns, m.z_rad, step)
            result = (step.y, step.nis, step.accepted)
        return result

    def _innovation(self, z_eff: float) -> tuple[float, float]:
        y = float(z_eff - (self.H @ self.kf.x)[0, 0])
        s = float((self.H @ self.kf.P @ self.H.T)[0, 0] + self.R[0, 0])
        return y, s

    def predict_only(self, t_ns: int) -> RollEstimate | None:
        """The prediction at ``t_ns`` from the last posterior (no measurement); None before one.

        Successive calls chain (each predicts from the previous call's time); the posterior
        the next measurement is fused with is kept apart, so these calls never change it.
        """
        if self._t_meas is None:
            return None
        if t_ns < self._kf_t:  # type: ignore[operator]
            self._restore_posterior()
        t_ns = max(t_ns, self._t_meas)
        if t_ns > self._kf_t:  # type: ignore[operator]
            self._predict_span(self._kf_t, t_ns)  # type: ignore[arg-type]
        self.stats.predictions += 1
        return self._estimate(t_ns, True, None, 0.0, 0.0, False)

    def is_valid(self, t_ns: int) -> bool:
        """Warm-up done and an accepted measurement within ``invalid_timeout_s`` of ``t_ns``."""
        p = self.params
        return (self._t_accepted is not None
                and self._accepted_since_reset >= p.warmup_updates
                and t_ns - self._t_accepted <= p.invalid_timeout_s * NS)

    def _estimate(self, t_ns: int, predict_only: bool, z: float | None, y: float, nis: float,
                  accepted: bool) -> RollEstimate:
        x = self.kf.x[:, 0].copy()
        P = self.kf.P.copy()
        u_now = -self.params.moment_gain_nm_per_m * self.piston.position_at(t_ns)
        roll = float(self.H[0] @ x + self.D * u_now)
        rate = float(self._rate_row @ x + self._rate_u * u_now)
        d = float(x[self.n_plant]) if self.params.estimate_disturbance else 0.0
        numbers = np.concatenate([x, P.ravel(), [roll, rate, y, nis]])
        if not np.all(np.isfinite(numbers)) or np.any(np.diag(P) < 0.0):
            # Never hand out a non-finite number: start again, and say so.
            self.reset('numeric')
            x = self.kf.x[:, 0].copy()
            P = self.kf.P.copy()
            return RollEstimate(t_ns, float(self.H[0] @ x), 0.0, 0.0, x, P, False,
                                predict_only, z, 0.0, 0.0, False)
        return RollEstimate(t_ns, roll, rate, d, x, P, self.is_valid(t_ns), predict_only, z,
                            y, nis, accepted)
