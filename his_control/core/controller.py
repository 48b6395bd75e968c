"""The LQR controller's run-time logic: state assembly, integral, limits, watchdog, modes.

Pure: time comes in as integer nanoseconds. One call per estimate::

    u = -K_si z,  z = [x_a, x_n..x_1, int x_1]    (see his_control.core.lqr)

then, in this order, the safety rules that make it fit to drive hardware:

* passive mode, an invalid estimate, a stale estimate or a stale piston position: u = 0
  (the speed loop holds the actuator where it is: the passive HIS of the paper);
* saturation at +/- ``max_speed_rad_s``;
* travel: never command towards an end it is at, and slow down over ``brake_distance_m``
  before ``travel_limit_m`` (set inside the rig's mechanical end stops);
* anti-windup: the roll integral is frozen while the command is limited in the direction the
  integral pushes it, and clamped to +/- ``integral_limit_rad_s``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from his_control.core.errors import ConfigError, SampleError
from his_control.core.lqr import LqrDesign, LqrDesignParams, design_lqr
from his_control.core.lti import TransferFunction
from his_control.core.params import Params, nested, param
from his_control.core.rate import RateCheckParams
from his_control.core.rig_description import RigDescription
from his_control.core.units import NS

#: the rig description's defaults (config/rig.yaml states the rig's own values)
RIG = RigDescription()


@dataclass(frozen=True)
class LqrControllerParams(Params):
    """Parameters of ``lqr_controller``."""

    model_file: str = param('models/paper_t0.yaml', 'plant model the gains are designed '
                            'from (the paper T0 or an FVI result)')
    mode: str = param('passive', 'passive: actuator held; active: LQR drives the motor',
                      choices=('passive', 'active'))
    rig_file: str = param('rig.yaml', 'rig description file (relative paths are looked up '
                          'in the package config folder): the defaults of design.lead_m_per_rev, '
                          'design.moment_gain_nm_per_m and max_speed_rad_s; read at start',
                          read_only=True)
    design: LqrDesignParams = nested(LqrDesignParams)
    max_speed_rad_s: float = param(RIG.max_speed_rad_s, 'command saturation (default: the '
                                   'rig\'s motor limit)', lo=0.0, lo_open=True,
                                   hi=5000.0)
    travel_limit_m: float = param(0.035, 'soft travel limit (inside the end stops)',
                                  lo=0.0, lo_open=True, hi=1.0)
    brake_distance_m: float = param(0.005, 'speed towards a limit falls to zero over this '
                                    'distance', lo=0.0, lo_open=True, hi=1.0)
    integral_limit_rad_s: float = param(0.5, 'clamp of the roll integral (anti-windup)',
                                        lo=0.0, lo_open=True, hi=100.0)
    estimate_timeout_s: float = param(0.05, 'watchdog: an estimate older than this stops '
                                      'the motor', lo=1e-3, hi=10.0)
    actuator_timeout_s: float = param(0.1, 'a piston position older than this stops the '
                                      'motor', lo=1e-3, hi=10.0)
    estimate_max_age_s: float = param(0.05, 'an estimate older than this on arrival is '
                                      'dropped (counted), never turned into a command',
                                      lo=1e-3, hi=10.0)
    future_stamp_tolerance_s: float = param(0.02, 'an estimate or actuator state stamped more '
                                            'than this ahead of the node clock is refused '
                                            '(counted)', lo=0.0, hi=1.0)
    #: the band of the command rate while active (one command per estimate: the LVDT sample
    #: rate): its own status '<node>: command rate'
    rate_check: RateCheckParams = nested(RateCheckParams)

    def check(self) -> None:
        if self.brake_distance_m >= self.travel_limit_m:
            raise ConfigError(f'brake_distance_m={self.brake_distance_m} must be smaller '
                              f'than travel_limit_m={self.travel_limit_m}')


@dataclass(frozen=True)
class Command:
    """One motor speed command (rad/s) and why it is what it is."""

    speed_rad_s: float
    status: str          # 'active', 'passive', 'invalid', 'stale', 'no_actuator'
    saturated: bool = False
    travel_limited: bool = False
    unconstrained_rad_s: float = 0.0


class LqrController:
    """Holds the gains (swapped whole), the roll integral and the last inputs' stamps."""

    def __init__(self, params: LqrControllerParams, design: LqrDesign) -> None:
        self.params = params
        self.design = design
        self.integral = 0.0
        self._last_est_ns: int | None = None      # last valid estimate (the integral's dt)
        self._last_seen_ns: int | None = None     # last estimate of any kind (the watchdog)
        self._last_roll = 0.0
        self._piston_m: float | None = None
        self._piston_ns: int | None = None
        self.count = {'active': 0, 'passive': 0, 'invalid': 0, 'stale': 0, 'no_actuator': 0,
                      'saturated': 0, 'travel_limited': 0}

    def swap(self, params: LqrControllerParams, design: LqrDesign) -> None:
        """Replace parameters and gains in one step; entering active mode starts bumpless."""
        if design.K_si.shape != self.design.K_si.shape:
            raise ConfigError('the new design has a different state count')
        if params.mode == 'active' and self.params.mode != 'active':
            self.integral = 0.0
        self.params = params
        self.design = design

    def reset(self) -> None:
        """Forget the run-time state: roll integral, last estimate, last piston position.

        For a (re)activation: what came in while the commands went nowhere must not drive
        the first ones (an integral wound up meanwhile would kick the actuator). The next
        commands are 'stale' / 'no_actuator' stops until fresh inputs arrive; counts stay.
        """
        self.integral = 0.0
        self._last_est_ns = None
        self._last_seen_ns = None
        self._last_roll = 0.0
        self._piston_m = None
        self._piston_ns = None

    def offer_piston(self, piston_m: float, stamp_ns: int) -> None:
        """The measured piston position (m); SampleError when non-finite."""
        if not math.isfinite(piston_m):
            raise SampleError(f'non-finite piston position {piston_m}')
        self._piston_m = piston_m
        self._piston_ns = stamp_ns

    def on_estimate(self, stamp_ns: int, valid: bool, states_si: np.ndarray) -> Command:
        """The command for one estimate; ``states_si`` = plant states x_1..x_n (SI)."""
        p = self.params
        self._last_seen_ns = stamp_ns
        states = np.asarray(states_si, dtype=float)
        if not valid or states.shape != (self.design.K_si.size - 2,) or \
                not np.all(np.isfinite(states)):
            self._last_est_ns = None
            return self._count(Command(0.0, 'invalid'))
        dt = 0.0
        if self._last_est_ns is not None and stamp_ns > self._last_est_ns:
            dt = (stamp_ns - self._last_est_ns) / NS
        elif self._last_est_ns is not None and stamp_ns < self._last_est_ns:
            self.integral = 0.0   # time went backwards (a looping bag): start afresh
        self._last_est_ns = stamp_ns
        roll = float(states[0])
        if p.mode != 'active':
            self.integral = 0.0
            self._last_roll = roll
            return self._count(Command(0.0, 'passive'))
        if self._piston_ns is None or self._piston_m is None or \
                stamp_ns - self._piston_ns > p.actuator_timeout_s * NS:
            return self._count(Command(0.0, 'no_actuator'))
        # Trapezoidal integral of roll, tentatively; kept only if not winding up.
        candidate = self.integral + 0.5 * (roll + self._last_roll) * dt
        candidate = min(max(candidate, -p.integral_limit_rad_s), p.integral_limit_rad_s)
        self._last_roll = roll
        cmd = self._limit(self._raw(self._piston_m, states, candidate))
        k_int = self.design.K_si[-1]
        pushes_further = (candidate - self.integral) * (-k_int) * cmd.unconstrained_rad_s > 0
        if not ((cmd.saturated or cmd.travel_limited) and pushes_further):
            self.integral = candidate
        return self._count(cmd)

    def watchdog(self, now_ns: int) -> Command | None:
        """A stop command when the last estimate is older than the timeout, else None.

        Any estimate counts, an invalid one too: it has had its zero command already
        (status 'invalid'), and the watchdog is for estimates that stop coming. Counting only
        valid ones would report a flagged-invalid estimate as 'stale'.
        """
        if self._last_seen_ns is None or \
                now_ns - self._last_seen_ns > self.params.estimate_timeout_s * NS:
            return self._count(Command(0.0, 'stale'))
        return None

    def _raw(self, piston_m: float, states: np.ndarray, integral: float) -> float:
        z = np.concatenate(([piston_m], states[::-1], [integral]))
        return float(-self.design.K_si @ z)

    def _limit(self, u: float) -> Command:
        p = self.params
        sat = min(max(u, -p.max_speed_rad_s), p.max_speed_rad_s)
        limited = travel_limited(sat, float(self._piston_m or 0.0), p.travel_limit_m,
                                 p.brake_distance_m, p.max_speed_rad_s)
        return Command(limited, 'active', saturated=sat != u, travel_limited=limited != sat,
                       unconstrained_rad_s=u)

    def _count(self, cmd: Command) -> Command:
        self.count[cmd.status] += 1
        self.count['saturated'] += cmd.saturated
        self.count['travel_limited'] += cmd.travel_limited
        return cmd


def travel_limited(speed_rad_s: float, piston_m: float, travel_limit_m: float,
                   brake_distance_m: float, max_speed_rad_s: float) -> float:
    """``speed_rad_s`` limited by the travel: towards the nearer limit (the sign of the
    piston position) at most ``max_speed_rad_s`` times the room left over
    ``brake_distance_m``, so 0 at ``travel_limit_m`` and beyond; away from it unchanged.
    The one travel rule of the controller and of the motor drive's guard."""
    room = travel_limit_m - abs(piston_m)   # distance left to the limit being approached
    if speed_rad_s * piston_m > 0.0:         # moving towards the nearer limit
        allowed = max_speed_rad_s * max(room, 0.0) / brake_distance_m
        if abs(speed_rad_s) > allowed:
            return math.copysign(allowed, speed_rad_s)
    return speed_rad_s


def make_controller(params: LqrControllerParams, plant_si: TransferFunction) -> LqrController:
    """Design the gains for ``plant_si`` and build the controller."""
    return LqrController(params, design_lqr(plant_si, params.design))
