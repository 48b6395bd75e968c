"""The motor drive's own safety rules, independent of the controller that sends the speeds.

Pure: time comes in as integer nanoseconds, the drive's state as plain values. ``motor_drive``
offers every speed command it receives (:meth:`DriveGuard.offer`) and asks, for each command
and each tick, what to send (:meth:`DriveGuard.decide`). In this order:

* ``fault``: the drive reports a problem, or the node has stopped it for one: 0;
* ``not_enabled``: the drive is not (yet, or no longer) enabled by the node: 0;
* ``estop``: the e-stop is latched: 0. It is set by the e-stop input (a topic: true asserts
  it) or by a request (a service), and cleared only by :meth:`DriveGuard.reset_estop`, which
  is refused while the input is still asserted;
* ``timeout``: no accepted command within ``command_timeout_s`` (from the command's stamp or
  its receipt on the node clock, whichever is earlier, as :class:`CommandGate` holds it, and
  from its receipt on the steady clock too: a node clock that stalls, sim time without
  ``/clock``, never holds a command): 0. Commands that are non-finite, unstamped, stamped
  ahead of the clock by more than ``future_stamp_tolerance_s``, stale or out of order are
  refused and counted (:class:`CommandGate`, :class:`StampGate`);
* ``travel_limit``: towards an end stop, the speed falls linearly to 0 over the last
  ``brake_distance_m`` before ``travel_limit_m`` (the controller's own rule,
  :func:`his_control.core.controller.travel_limited`), from the drive's own feedback:
  piston = (motor angle - ``centre_motor_rad``) / 2 pi x lead; away from it, free;
* ``clamped``: ``|speed|`` above ``max_speed_rad_s`` is clamped (each such command
  counted in ``clamps``);
* ``ok``: the command as given.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from his_control.core.command_gate import HeldCommand
from his_control.core.controller import travel_limited
from his_control.core.errors import ConfigError
from his_control.core.params import Params, param
from his_control.core.rig_description import RigDescription

#: Why the speed sent is what it is.
REASONS = ('ok', 'timeout', 'estop', 'travel_limit', 'clamped', 'fault', 'not_enabled')
#: The reasons for which the motor is stopped (speed 0 whatever was asked).
STOP_REASONS = ('timeout', 'estop', 'fault', 'not_enabled')

RIG = RigDescription()


@dataclass(frozen=True)
class DriveGuardParams(Params):
    """The guard's limits; lead, travel limit and speed limit default to the rig's."""

    command_timeout_s: float = param(0.1, 'no accepted speed command for this long: the '
                                     'motor is commanded 0', lo=1e-3, hi=10.0)
    future_stamp_tolerance_s: float = param(0.02, 'a command stamped more than this ahead '
                                            'of the node clock is refused (counted)',
                                            lo=0.0, hi=1.0)
    max_speed_rad_s: float = param(RIG.max_speed_rad_s, 'the speed sent never exceeds this '
                                   '(default: the rig\'s motor limit)', lo=0.0,
                                   lo_open=True, hi=5000.0)
    lead_m_per_rev: float = param(RIG.lead_m_per_rev, 'ball-screw lead: piston travel per '
                                  'motor turn (default: the rig\'s)', lo=0.0, lo_open=True,
                                  hi=1.0)
    travel_limit_m: float = param(RIG.travel_limit_m, 'piston travel allowed either side of '
                                  'the centre (default: the rig\'s end stops)', lo=0.0,
                                  lo_open=True, hi=1.0)
    brake_distance_m: float = param(0.005, 'speed towards a travel limit falls linearly to 0 '
                                    'over this distance before it', lo=0.0, lo_open=True,
                                    hi=1.0)
    centre_motor_rad: float = param(0.0, 'motor angle (drive feedback) with the piston at '
                                    'its centre', lo=-1e9, hi=1e9)

    def check(self) -> None:
        if self.brake_distance_m >= self.travel_limit_m:
            raise ConfigError(f'brake_distance_m={self.brake_distance_m} must be smaller '
                              f'than travel_limit_m={self.travel_limit_m}')

    def piston_m(self, motor_rad: float) -> float:
        """The piston position (m from the centre) for a motor angle (rad)."""
        return (motor_rad - self.centre_motor_rad) / (2.0 * math.pi) * self.lead_m_per_rev

    def piston_speed_m_s(self, motor_rad_s: float) -> float:
        return motor_rad_s / (2.0 * math.pi) * self.lead_m_per_rev


@dataclass(frozen=True)
class Decision:
    """What to send to the drive, and why."""

    speed_rad_s: float
    reason: str               # one of REASONS
    requested_rad_s: float    # the command in force before the limits (0 when stopped)
    piston_m: float | None = None

    @property
    def stopped(self) -> bool:
        return self.reason in STOP_REASONS


class DriveGuard(HeldCommand):
    """The command in force, the e-stop latch and the counts (:class:`HeldCommand`), and the
    drive's rules (see the module)."""

    def __init__(self, params: DriveGuardParams) -> None:
        super().__init__(params.command_timeout_s, params.future_stamp_tolerance_s,
                         params.max_speed_rad_s, REASONS)
        self.params = params

    def set_params(self, params: DriveGuardParams) -> None:
        """New limits (a run-time change): the counts stay, the command in force is
        forgotten (the next fresh one moves the motor, under the new limits)."""
        self.params = params
        self.renew(params.command_timeout_s, params.future_stamp_tolerance_s,
                   params.max_speed_rad_s)

    # --- the decision ---------------------------------------------------------------------
    def decide(self, now_ns: int, steady_ns: int, motor_rad: float | None, *,
               enabled: bool, fault: bool = False) -> Decision:
        """The speed to send at ``now_ns`` (node clock) / ``steady_ns`` (steady clock), with
        the drive's motor angle (None: no feedback), whether the node has the drive enabled
        and whether it is stopped for a fault. Counted by reason."""
        p = self.params
        piston = None if motor_rad is None else p.piston_m(motor_rad)
        requested, fresh = self.requested(now_ns, steady_ns)
        if fault:
            return self._count(Decision(0.0, 'fault', 0.0, piston))
        if not enabled:
            return self._count(Decision(0.0, 'not_enabled', 0.0, piston))
        if self.estop_latched:
            return self._count(Decision(0.0, 'estop', 0.0, piston))
        if not fresh:
            return self._count(Decision(0.0, 'timeout', 0.0, piston))
        speed = self.clamp(requested)
        clamped = speed != requested
        if piston is None:
            # No position: the travel rule cannot be applied, so nothing moves.
            return self._count(Decision(0.0, 'travel_limit', requested, piston))
        limited = travel_limited(speed, piston, p.travel_limit_m, p.brake_distance_m,
                                 p.max_speed_rad_s)
        if limited != speed:
            return self._count(Decision(limited, 'travel_limit', requested, piston))
        return self._count(Decision(speed, 'clamped' if clamped else 'ok', requested, piston))

    def _count(self, decision: Decision) -> Decision:
        self.count(decision.reason)
        return decision
