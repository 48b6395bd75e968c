"""Kalman roll estimator: LVDT pairs -> roll measurement -> filter on the identified plant.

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
``Q_d = int_0^dt e^{A s} Q_c e^{A^T s} ds`` (Van Loan, with scaling and squaring so a long dt
cannot overflow). The known input of a step is held at its mean over the step (the trapezoid of
the piston positions at the step's ends), which the exact ZOH then integrates.

Predict rate: the filter runs one predict and one update per measurement, with dt the real time
since the previous one. Predictions over longer spans (gaps) are made in sub-steps no longer
than ``1 / predict_rate_hz``, each with its own piston input. While measurements are missing,
:meth:`RollKalmanFilter.predict_only` gives predictions from the last posterior (the node calls
it at ``predict_rate_hz``); they never change what the next measurement is fused with.

Gate: a measurement with ``NIS = y^2 / S > gate_sigma^2`` is counted and not used.

Jumps: a drop test is a sudden step of d that the random walk cannot follow at once (and the
T0 plant, zero at +109 rad/s, first rolls the rig the wrong way for 18 ms). So at every
measurement the filter also tests the hypothesis that d stepped by an unknown ``nu`` right
after one of the measurements of the last ``jump_window_s`` (the generalised likelihood ratio
test of Willsky and Jones, here with the prior ``nu ~ N(0, sigma_J^2)``, ``sigma_J =
initial_disturbance_sigma_nm``: a Bayes factor). A step at ``theta`` adds ``G_k nu`` to the
innovation of every later measurement k; the signature ``G_k = H (a_k - b_k)`` follows from
the true state's deviation (``a = e_d`` at theta, then ``a <- Phi a``) and the filter's
reaction to it (``b = 0``, ``b <- Phi b``, after a fused measurement ``b <- b + K G``). Over
the m measurements since theta, with ``beta = sum G y / S``, ``c = sum G^2 / S``,
``q = sum y^2 / S``::

    2 ln BF = beta^2 / (c + sigma_J^-2) - ln(1 + sigma_J^2 c) - sum_rejected max(0, NIS - k^2)
    nu_hat  = beta / (c + sigma_J^-2),      r = q - 2 nu_hat beta + nu_hat^2 c  (residual)

The last term prices a measurement the gate rejected as a possible outlier: without a jump it
costs ``k^2 = jump_outlier_sigma^2``, not its NIS, so a short burst of outliers is no evidence
of a jump (a drop's evidence comes from measurements the gate accepts). A jump is declared at
the onset with the largest Bayes factor among those with ``2 ln BF >= jump_sigma^2``, at
least ``jump_confirm_s`` and two measurements since the onset, and a residual that a step
explains: ``r`` within the chi-square bound with m - 1 degrees of freedom at the gate's tail
probability ``P(chi2_1 > gate_sigma^2)``. The confirmation time must exceed the wrong-way
start: within it a later onset fits the step with the wrong sign (a negative step first
rolls the rig up), and a burst of spikes looks like the start of a large step. A spike or a
burst of spikes is refused (no step of d makes the roll jump and come back), and so is a
lasting sensor step (no step of d makes the roll step).

At a jump the filter goes back to its posterior at the onset, widens d by ``sigma_J^2`` and
fuses every measurement since again, gated: the fit starts where the step did, however many
samples the window holds, and a spike inside stays rejected. The hypotheses are then built
again from the measurements after the onset, so a later jump can refine this one. Windows
and times are in seconds and the test in likelihoods, so it behaves alike at any sample
rate. Jumps need the disturbance state (``estimate_disturbance``); ``jump_window_s: 0``
turns them off.

Lasting disagreement: when every measurement has been rejected for ``outlier_timeout_s``
since the last accepted one (and at least two in a row), the filter restarts from the
measurements.

Resets (state and covariance to the initial ones, counted by reason): a stamp before the last
measurement (a looping bag), a measurement after more than ``invalid_timeout_s`` without one, a
lasting disagreement, a non-finite number. Valid: ``warmup_updates`` accepted measurements since
the last reset and the newest no older than ``invalid_timeout_s``. No output holds a non-finite
number: the filter resets and flags the output invalid instead.

Time is integer nanoseconds everywhere; no clock is read here.
"""
from __future__ import annotations

import bisect
import math
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field, fields

import numpy as np
import scipy.linalg
import scipy.stats
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

from his_control.core.errors import ConfigError, SampleError
from his_control.core.lti import TransferFunction, observability_form, zoh
from his_control.core.lvdt import roll_from_displacements
from his_control.core.params import Params, param

FloatArray = NDArray[np.float64]

NS = 1_000_000_000

#: The rig's LVDT noise (sim_rig.yaml: 0.01 V at 100 V/m = 1e-4 m per sensor), through
#: phi = (z_l - z_r) / 2a at a = 0.5 m: the two sensors' noise adds in quadrature.
_LVDT_NOISE_M = 0.01 / 100.0
DEFAULT_MEASUREMENT_NOISE_RAD = math.sqrt(2.0) * _LVDT_NOISE_M / (2.0 * 0.5)

PISTON_SPEED_SOURCES = ('state', 'command', 'none')
SIDES = ('left', 'right')
RESET_REASONS = ('time_jump', 'stale', 'outliers', 'numeric')
_MAX_SUBSTEPS = 1000


@dataclass(frozen=True)
class RollEstimatorParams(Params):
    """Everything the roll estimator is configured by (node ``roll_estimator``)."""

    model_file: str = param('models/paper_t0.yaml', 'plant model file (relative paths are '
                            'looked up in the package config folder); read at start only',
                            read_only=True)
    lever_arm_m: float = param(0.5, 'distance of each LVDT from the roll centre; must match '
                               'the rig', lo=0.01, hi=5.0, read_only=True)
    moment_gain_nm_per_m: float = param(1630.0, 'anti-roll moment of the HIS actuator per '
                                        'metre of piston travel; must match the rig',
                                        lo=0.0, lo_open=True, hi=1e7, read_only=True)
    lead_m_per_rev: float = param(0.005, 'ball-screw lead: piston travel per motor turn '
                                  '(piston speed from a motor speed command)',
                                  lo=0.0, lo_open=True, hi=0.1, read_only=True)
    piston_speed_source: str = param('state', 'speed used to extrapolate the piston past its '
                                     'last sample: state (his_piston velocity, else the '
                                     'command), command (lead / 2 pi x motor speed command), '
                                     'none (hold the last position)',
                                     choices=PISTON_SPEED_SOURCES)
    max_extrapolation_s: float = param(0.05, 'the piston is extrapolated at most this far '
                                       'past its last sample, then held', lo=0.0, hi=1.0)
    piston_range_m: float = param(0.1, 'piston positions beyond +/- this are refused as '
                                  'faulty; extrapolation is clamped to it',
                                  lo=0.0, lo_open=True, hi=1.0, read_only=True)
    pair_tolerance_s: float = param(0.001, 'left and right samples are paired when their '
                                    'stamps differ by at most this', lo=0.0, hi=0.1)
    measurement_noise_rad: float = param(DEFAULT_MEASUREMENT_NOISE_RAD, 'measured roll noise, '
                                         '1 sigma (default: the rig LVDTs, 1e-4 m each)',
                                         lo=0.0, lo_open=True, hi=1.0)
    process_noise_nm_sqrt_s: float = param(0.2, 'white roll moment entering with the input: '
                                           'sqrt of its spectral density, N*m*sqrt(s)',
                                           lo=0.0, hi=1e5)
    estimate_disturbance: bool = param(True, 'estimate the roll actuator moment as a '
                                       'random-walk state (the drop test is a step of it)',
                                       read_only=True)
    disturbance_random_walk_nm_per_sqrt_s: float = param(
        10.0, 'random-walk intensity of the disturbance moment, N*m/sqrt(s)', lo=0.0, hi=1e6)
    initial_roll_sigma_rad: float = param(0.1, 'initial 1 sigma of x1 (roll angle)',
                                          lo=0.0, lo_open=True, hi=10.0)
    initial_rate_sigma_rad_s: float = param(1.0, 'initial 1 sigma of x2..xn (x2: roll rate '
                                            'less b1 w, rad/s; higher states in their units)',
                                            lo=0.0, lo_open=True, hi=1e4)
    initial_disturbance_sigma_nm: float = param(100.0, 'initial 1 sigma of the disturbance; '
                                                'also the prior 1 sigma of a jump of it',
                                                lo=0.0, lo_open=True, hi=1e6)
    gate_sigma: float = param(5.0, 'innovation gate: a measurement whose normalised '
                              'innovation exceeds this many sigma is rejected; its tail '
                              'probability also bounds the residual of a jump',
                              lo=1.0, hi=1000.0)
    outlier_timeout_s: float = param(0.05, 'after rejecting every measurement (two or more) '
                                     'for this long since the last accepted one, the filter '
                                     'restarts from the measurements', lo=1e-3, hi=60.0)
    jump_window_s: float = param(0.05, 'a step of the disturbance (a drop) is searched for '
                                 'with its onset up to this far back; 0: no jump test',
                                 lo=0.0, hi=1.0)
    jump_confirm_s: float = param(0.025, 'a step of the disturbance is declared only once it '
                                  'has been seen this long after its onset: longer than the '
                                  'wrong-way start of a non-minimum-phase plant (T0: 18 ms), '
                                  'within which a later onset fits it with the wrong sign',
                                  lo=0.0, hi=1.0)
    jump_sigma: float = param(5.0, 'a step of the disturbance is declared when the evidence '
                              'for it, 2 ln(Bayes factor), exceeds this squared',
                              lo=1.0, hi=1000.0)
    jump_outlier_sigma: float = param(3.0, 'in the jump test a rejected measurement may be an '
                                      'outlier: without a jump it costs this squared, not its '
                                      'NIS (2 ln(1/p), p = 1 %: 3.0), so a short burst of '
                                      'outliers is no evidence of a jump', lo=0.0, hi=1000.0)
    warmup_updates: int = param(10, 'accepted measurements after a (re)start before the '
                                'estimate is flagged valid', lo=1, hi=1000000)
    measurement_timeout_s: float = param(0.05, 'after this without measurements: predict '
                                         'only (growing covariance)', lo=1e-3, hi=10.0)
    invalid_timeout_s: float = param(0.5, 'after this without an accepted measurement the '
                                     'estimate is flagged invalid', lo=1e-3, hi=60.0)
    predict_rate_hz: float = param(100.0, 'rate of predictions while measurements are '
                                   'missing; also the longest prediction sub-step',
                                   lo=1.0, hi=10000.0, read_only=True)
    future_stamp_tolerance_s: float = param(0.02, 'a sample, actuator state or command stamped '
                                            'more than this ahead of the node clock is '
                                            'refused (counted)', lo=0.0, hi=1.0,
                                            read_only=True)

    def check(self) -> None:
        if self.invalid_timeout_s <= self.measurement_timeout_s:
            raise ConfigError(f'invalid_timeout_s={self.invalid_timeout_s} must exceed '
                              f'measurement_timeout_s={self.measurement_timeout_s}')
        if self.jump_window_s > 0.0 and self.jump_confirm_s >= self.jump_window_s:
            raise ConfigError(f'jump_confirm_s={self.jump_confirm_s} must be shorter than '
                              f'jump_window_s={self.jump_window_s}')


#: Parameters that may change while running; the others shape the filter and need a restart.
LIVE_PARAMS = frozenset({
    'measurement_noise_rad', 'process_noise_nm_sqrt_s', 'disturbance_random_walk_nm_per_sqrt_s',
    'gate_sigma', 'outlier_timeout_s', 'jump_window_s', 'jump_confirm_s', 'jump_sigma',
    'jump_outlier_sigma', 'warmup_updates', 'measurement_timeout_s', 'invalid_timeout_s',
    'pair_tolerance_s', 'initial_roll_sigma_rad', 'initial_rate_sigma_rad_s',
    'initial_disturbance_sigma_nm', 'piston_speed_source', 'max_extrapolation_s'})


def check_live_change(old: RollEstimatorParams, new: RollEstimatorParams) -> None:
    """Raise ConfigError naming the changed parameters that take effect only at start."""
    frozen = [f.name for f in fields(old)
              if f.name not in LIVE_PARAMS and getattr(old, f.name) != getattr(new, f.name)]
    if frozen:
        raise ConfigError(f'{", ".join(frozen)} take effect only at start: restart '
                          'roll_estimator')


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
    e = scipy.linalg.expm(block * h)
    phi = e[n:, n:].T
    q = phi @ e[:n, n:]
    for _ in range(k):
        q = q + phi @ q @ phi.T
        phi = phi @ phi
    return 0.5 * (q + q.T)


# --- left/right pairing ---------------------------------------------------------------------

@dataclass(frozen=True)
class DisplacementPair:
    """A left and a right displacement sample taken together; ``t_ns`` is their mean stamp."""

    t_ns: int
    z_left_m: float
    z_right_m: float
    t_left_ns: int
    t_right_ns: int


class DisplacementPairer:
    """Pairs left and right samples whose stamps differ by at most ``tolerance_ns``.

    Each side is a stream in stamp order; the sides may arrive interleaved in any order. A new
    sample pairs with the closest waiting sample of the other side within the tolerance; the
    samples it passes over can no longer pair without crossing and are dropped, as is a
    waiting sample once the other side is more than the tolerance past it, or when a buffer
    exceeds ``max_waiting``. Dropped samples are counted in ``unmatched``. A stamp earlier than
    its side's newest (a looping bag) empties both buffers and counts a ``time_jump``.
    """

    def __init__(self, tolerance_ns: int, max_waiting: int = 64) -> None:
        self.tolerance_ns = int(tolerance_ns)
        self.max_waiting = max_waiting
        self._waiting: dict[str, list[tuple[int, float]]] = {s: [] for s in SIDES}
        self._newest: dict[str, int | None] = {s: None for s in SIDES}
        self.paired = 0
        self.unmatched = 0
        self.time_jumps = 0

    def offer(self, side: str, t_ns: int, z_m: float) -> DisplacementPair | None:
        """Take one sample (m); the pair it completes, or None. SampleError if non-finite."""
        if side not in SIDES:
            raise SampleError(f'side {side!r}: must be left or right')
        if not math.isfinite(z_m):
            raise SampleError(f'non-finite {side} displacement {z_m}')
        other = 'right' if side == 'left' else 'left'
        newest = self._newest[side]
        if newest is not None and t_ns < newest:
            self.time_jumps += 1
            for s in SIDES:
                self.unmatched += len(self._waiting[s])
                self._waiting[s].clear()
                self._newest[s] = None
        self._newest[side] = t_ns
        pair = None
        waiting = self._waiting[other]
        best = min(range(len(waiting)), key=lambda i: abs(waiting[i][0] - t_ns), default=None)
        if best is not None and abs(waiting[best][0] - t_ns) <= self.tolerance_ns:
            t_o, z_o = waiting[best]
            self.unmatched += best + len(self._waiting[side])
            del waiting[:best + 1]
            self._waiting[side].clear()
            left, right = ((t_ns, z_m), (t_o, z_o)) if side == 'left' else \
                ((t_o, z_o), (t_ns, z_m))
            pair = DisplacementPair((left[0] + right[0]) // 2, left[1], right[1],
                                    left[0], right[0])
            self.paired += 1
        else:
            self._waiting[side].append((t_ns, z_m))
        self._prune()
        return pair

    def _prune(self) -> None:
        for side, other in (('left', 'right'), ('right', 'left')):
            waiting = self._waiting[side]
            horizon = self._newest[other]
            keep_from = 0
            if horizon is not None:
                while keep_from < len(waiting) and \
                        waiting[keep_from][0] < horizon - self.tolerance_ns:
                    keep_from += 1
            keep_from = max(keep_from, len(waiting) - self.max_waiting)
            if keep_from:
                self.unmatched += keep_from
                del waiting[:keep_from]

    def waiting(self) -> int:
        """Samples held for a partner now."""
        return sum(len(w) for w in self._waiting.values())


# --- piston position (the known input) ------------------------------------------------------

class PistonTrack:
    """The HIS piston position over time (m), from actuator states, for the known input.

    Between samples: linear interpolation. Past the newest sample: extrapolated with the piston
    speed (``piston_speed_source``) for at most ``max_extrapolation_s``, then held. Before the
    oldest sample kept: held. No sample yet: 0 (the actuator centred). Always clamped to
    +/- ``piston_range_m``. A sample stamped before the newest (a looping bag) restarts it.
    """

    def __init__(self, params: RollEstimatorParams) -> None:
        self.params = params
        self._t: list[int] = []
        self._x: list[float] = []
        self._state_speed: float | None = None
        self._command_speed: float | None = None
        self.refused = 0

    def offer_state(self, t_ns: int, position_m: float,
                    velocity_m_s: float | None = None) -> None:
        """An actuator state: piston position (m) and, if known, its speed (m/s)."""
        limit = self.params.piston_range_m
        if not math.isfinite(position_m) or abs(position_m) > limit:
            self.refused += 1
            raise SampleError(f'piston position {position_m} outside +/- {limit} m')
        if self._t and t_ns < self._t[-1]:
            self._t.clear()
            self._x.clear()
        self._t.append(t_ns)
        self._x.append(position_m)
        # Keep what a prediction over a gap can still ask for (gaps end at invalid_timeout_s).
        horizon = t_ns - int((self.params.invalid_timeout_s + 1.0) * NS)
        cut = bisect.bisect_left(self._t, horizon)
        if cut > 0 or len(self._t) > 100_000:
            cut = max(cut, len(self._t) - 100_000)
            del self._t[:cut]
            del self._x[:cut]
        ok = velocity_m_s is not None and math.isfinite(velocity_m_s)
        self._state_speed = float(velocity_m_s) if ok else None  # type: ignore[arg-type]

    def offer_motor_command(self, speed_rad_s: float) -> None:
        """A motor speed command (rad/s): piston speed = lead / (2 pi) * motor speed."""
        if not math.isfinite(speed_rad_s):
            self.refused += 1
            raise SampleError(f'non-finite motor speed command {speed_rad_s}')
        self._command_speed = self.params.lead_m_per_rev / (2.0 * math.pi) * speed_rad_s

    def speed_m_s(self) -> float:
        """The speed used to extrapolate past the newest sample (m/s)."""
        source = self.params.piston_speed_source
        if source == 'state' and self._state_speed is not None:
            return self._state_speed
        if source in ('state', 'command') and self._command_speed is not None:
            return self._command_speed
        return 0.0

    def position_at(self, t_ns: int) -> float:
        """Piston position (m) at ``t_ns``."""
        if not self._t:
            return 0.0
        limit = self.params.piston_range_m
        if t_ns >= self._t[-1]:
            ahead = min((t_ns - self._t[-1]) / NS, self.params.max_extrapolation_s)
            x = self._x[-1] + self.speed_m_s() * ahead
        elif t_ns <= self._t[0]:
            x = self._x[0]
        else:
            i = bisect.bisect_right(self._t, t_ns)
            t0, t1 = self._t[i - 1], self._t[i]
            f = (t_ns - t0) / (t1 - t0) if t1 > t0 else 1.0
            x = self._x[i - 1] + f * (self._x[i] - self._x[i - 1])
        return min(max(x, -limit), limit)

    @property
    def has_samples(self) -> bool:
        """True once an actuator state has been taken."""
        return bool(self._t)


# --- the filter -----------------------------------------------------------------------------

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


class JumpBank:
    """Step hypotheses for d, one per onset in the jump window (module docstring, Jumps).

    Row i: d steps by ``nu`` right after the measurement at ``t_ns[i]``. ``a`` (N, n_x) is the
    true state's deviation per unit ``nu``, ``b`` (N, n_x) the filter estimate's, and
    ``beta`` (1/(N·m)), ``c`` (1/(N·m)^2), ``q``, ``excess``, ``m`` (N,) the sums over the
    measurements since the onset: ``sum G y / S``, ``sum G^2 / S``, ``sum y^2 / S``, the NIS
    of rejected ones beyond the outlier cost, and their number; ``G = H (a - b)``
    (rad/(N·m)) is the innovation signature. Rows are kept oldest first in preallocated
    arrays, so adding one and dropping the oldest cost no copy of the others.
    """

    _BETA, _C, _Q, _EXCESS, _M = range(5)

    def __init__(self, direction: FloatArray, H: FloatArray, capacity: int = 64) -> None:
        """``direction`` (n_x,): the state change of a unit step (e_d); ``H`` (1, n_x)."""
        self._e_d = np.array(direction, dtype=float)
        self._h = np.array(H[0], dtype=float)
        n = self._e_d.size
        self._a = np.zeros((capacity, n))
        self._b = np.zeros((capacity, n))
        self._sums = np.zeros((capacity, 5))
        self._t = np.zeros(capacity, dtype=np.int64)
        self._lo = 0
        self._hi = 0

    def clear(self) -> None:
        """No hypotheses."""
        self._lo = self._hi = 0

    def __len__(self) -> int:
        return self._hi - self._lo

    @property
    def t_ns(self) -> NDArray[np.int64]:
        """Onset stamps (ns), oldest first, shape (N,)."""
        return self._t[self._lo:self._hi]

    @property
    def m(self) -> NDArray[np.int64]:
        """Measurements since each onset, shape (N,)."""
        return self._sums[self._lo:self._hi, self._M].astype(np.int64)

    def observe(self, phi: FloatArray, y: float, s: float, gain: FloatArray | None,
                excess: float = 0.0) -> None:
        """A measurement: the filter's transition since the previous one ``phi`` (n_x, n_x),
        its prior innovation ``y`` (rad) of variance ``s`` (rad^2), its gain (n_x,) if fused,
        and for a rejected one ``excess``, the part of its NIS that the no-jump hypothesis
        does not pay (to it the measurement may be an outlier).
        """
        lo, hi = self._lo, self._hi
        if lo == hi:
            return
        a = self._a[lo:hi] @ phi.T
        b = self._b[lo:hi] @ phi.T
        g = (a - b) @ self._h
        sums = self._sums[lo:hi]
        sums[:, self._BETA] += g * (y / s)
        sums[:, self._C] += g * g / s
        sums[:, self._Q] += y * y / s
        sums[:, self._EXCESS] += excess
        sums[:, self._M] += 1.0
        if gain is not None:
            b += np.outer(g, gain)
        self._a[lo:hi] = a
        self._b[lo:hi] = b

    def add_onset(self, t_ns: int) -> None:
        """A new hypothesis: the step right after the newest measurement, at ``t_ns``."""
        if self._hi == self._t.size:
            n = len(self)
            if 2 * n > self._t.size:     # full: twice the room
                self._a = np.concatenate([self._a, np.zeros_like(self._a)])
                self._b = np.concatenate([self._b, np.zeros_like(self._b)])
                self._sums = np.concatenate([self._sums, np.zeros_like(self._sums)])
                self._t = np.concatenate([self._t, np.zeros_like(self._t)])
            for arr in (self._a, self._b, self._sums, self._t):
                arr[:n] = arr[self._lo:self._hi]
            self._lo, self._hi = 0, n
        i = self._hi
        self._a[i] = self._e_d
        self._b[i] = 0.0
        self._sums[i] = 0.0
        self._t[i] = t_ns
        self._hi += 1

    def drop_oldest(self, k: int) -> None:
        """Forget the ``k`` oldest hypotheses (their onsets left the window)."""
        self._lo = min(self._lo + max(k, 0), self._hi)

    def evidence(self, sigma_nm: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Per hypothesis: ``2 ln BF``, the step ``nu_hat`` (N·m) and the residual ``r``.

        The Bayes factor is against no jump, with the prior ``nu ~ N(0, sigma_nm^2)`` and
        rejected measurements priced as outliers (less ``excess``); shapes (N,).
        """
        sums = self._sums[self._lo:self._hi]
        beta, c, q = sums[:, self._BETA], sums[:, self._C], sums[:, self._Q]
        prec = 1.0 / sigma_nm ** 2
        lbf2 = beta ** 2 / (c + prec) - np.log1p(c / prec) - sums[:, self._EXCESS]
        nu = beta / (c + prec)
        resid = q - 2.0 * nu * beta + nu * nu * c
        return lbf2, nu, resid

    def detect(self, sigma_nm: float, threshold: float, latest_onset_ns: int,
               bounds: Callable[[NDArray[np.int64]], FloatArray]) -> int | None:
        """The row of the most likely step with its onset no later than ``latest_onset_ns``,
        at least two measurements since, ``2 ln BF >= threshold`` and a residual within
        ``bounds(m - 1)``; None if there is none."""
        lbf2, _nu, resid = self.evidence(sigma_nm)
        m = self.m
        ok = (m >= 2) & (self.t_ns <= latest_onset_ns) & (lbf2 >= threshold)
        if not np.any(ok):
            return None
        ok &= resid <= bounds(np.maximum(m - 1, 0))
        if not np.any(ok):
            return None
        return int(np.argmax(np.where(ok, lbf2, -np.inf)))


class RollKalmanFilter:
    """Kalman filter on the plant (module docstring), on filterpy's ``KalmanFilter``.

    ``update(t_ns, z)`` predicts over the real time since the previous measurement and fuses
    the measured roll ``z`` (rad) unless the innovation gate refuses it.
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
        self.piston = PistonTrack(params)
        self.stats = FilterStats()
        self.kf = KalmanFilter(dim_x=n, dim_z=1, dim_u=1)
        self._cache: OrderedDict[int, tuple[FloatArray, FloatArray, FloatArray]] = OrderedDict()
        self._bounds = np.zeros(0)
        self._bounds_gate = math.nan
        # A jump is a unit step of d; without d there is no jump test (a zero direction).
        self._jump_direction = np.zeros(n)
        if aug:
            self._jump_direction[n_p] = 1.0
        self._restart()

    # --- model and discretisation ----------------------------------------------------------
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

    def known_input_nm(self, t0_ns: int, t1_ns: int) -> float:
        """Mean known moment u = -g x_a over [t0, t1] (N·m): trapezoid of the piston ends."""
        xa = 0.5 * (self.piston.position_at(t0_ns) + self.piston.position_at(t1_ns))
        return -self.params.moment_gain_nm_per_m * xa

    def set_params(self, params: RollEstimatorParams) -> None:
        """Take a run-time change (ConfigError if a start-only parameter changed)."""
        check_live_change(self.params, params)
        noise_changed = (params.process_noise_nm_sqrt_s != self.params.process_noise_nm_sqrt_s
                         or params.disturbance_random_walk_nm_per_sqrt_s !=
                         self.params.disturbance_random_walk_nm_per_sqrt_s)
        self.params = params
        self.piston.params = params
        if noise_changed:
            self._cache.clear()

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
    def initialised(self) -> bool:
        """True once a measurement has been taken since the last reset."""
        return self._t_meas is not None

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
        estimate is the prediction). Then the jump test (module docstring): when it finds a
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
        return self.jump_bank.detect(p.initial_disturbance_sigma_nm, p.jump_sigma ** 2,
                                     latest, self._residual_bounds)

    def _residual_bounds(self, dof: NDArray[np.int64]) -> FloatArray:
        """Chi-square bounds for ``dof`` (>= 1) at the gate's tail probability, cached."""
        gate = self.params.gate_sigma
        need = int(dof.max(initial=0)) + 1
        if self._bounds_gate != gate or self._bounds.size < need:
            tail = math.erfc(gate / math.sqrt(2.0))     # P(chi2_1 > gate^2)
            size = max(need, 2 * self._bounds.size, 64)
            bounds = np.full(size, math.inf)
            if tail > 0.0:                              # else every residual passes
                bounds[1:] = scipy.stats.chi2.isf(tail, np.arange(1, size))
            bounds[0] = 0.0
            self._bounds = np.where(np.isnan(bounds), math.inf, bounds)
            self._bounds_gate = gate
        return self._bounds[dof]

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


# --- the whole estimator --------------------------------------------------------------------

class RollEstimator:
    """Pairing, roll from displacements, piston track and filter: what the node drives."""

    def __init__(self, params: RollEstimatorParams, plant_si: TransferFunction) -> None:
        self.params = params
        self.filter = RollKalmanFilter(params, plant_si)
        self.pairer = DisplacementPairer(int(round(params.pair_tolerance_s * NS)))
        self.samples_refused = 0

    def offer_displacement(self, side: str, t_ns: int, z_m: float) -> list[RollEstimate]:
        """One LVDT sample (m); the estimates it produced (none until it completes a pair).

        Raises SampleError for an unusable sample or pair (counted in ``samples_refused``).
        """
        try:
            pair = self.pairer.offer(side, t_ns, z_m)
            if pair is None:
                return []
            roll = roll_from_displacements(pair.z_left_m, pair.z_right_m,
                                           self.params.lever_arm_m)
        except SampleError:
            self.samples_refused += 1
            raise
        return [self.filter.update(pair.t_ns, roll)]

    def offer_actuator_state(self, t_ns: int, position_m: float,
                             velocity_m_s: float | None = None) -> None:
        """The piston position (m) and speed (m/s, if known) at ``t_ns``; SampleError if bad."""
        self.filter.piston.offer_state(t_ns, position_m, velocity_m_s)

    def offer_motor_command(self, speed_rad_s: float) -> None:
        """The motor speed command in force (rad/s); SampleError if non-finite."""
        self.filter.piston.offer_motor_command(speed_rad_s)

    def tick(self, t_ns: int) -> RollEstimate | None:
        """A prediction at ``t_ns`` when measurements have stopped for measurement_timeout_s."""
        last = self.filter.last_measurement_ns
        if last is None or t_ns - last <= self.params.measurement_timeout_s * NS:
            return None
        return self.filter.predict_only(t_ns)

    def set_params(self, params: RollEstimatorParams) -> None:
        """Take a run-time change; ConfigError (nothing changes) for a start-only one."""
        self.filter.set_params(params)
        self.params = params
        self.pairer.tolerance_ns = int(round(params.pair_tolerance_s * NS))

    def status(self, t_ns: int) -> str:
        """'waiting' (no measurement yet), 'tracking', 'predicting' or 'invalid' at ``t_ns``."""
        last = self.filter.last_measurement_ns
        if last is None:
            return 'waiting'
        if not self.filter.is_valid(t_ns):
            return 'invalid'
        if t_ns - last > self.params.measurement_timeout_s * NS:
            return 'predicting'
        return 'tracking'
