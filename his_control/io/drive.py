"""The motor drive behind one small interface: what ``motor_drive`` needs of any servo drive.

A backend (:mod:`.canopen_drive`: CiA 402 over CANopen; :mod:`.analog_drive`: a +-10 V
velocity command through an IIO DAC) converts the drive's own units once, from its
configuration, so everything above this interface is SI: the motor shaft's angle in rad, its
speed in rad/s. Adding a drive is one file that implements :class:`MotorDrive`.

No ROS and no clock of its own: every call that depends on time takes ``now_ns`` (monotonic
nanoseconds, the caller's), so the timeouts are testable without waiting.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

from his_control.core.errors import HisControlError

#: Drive states, named after CiA 402's power state machine; a backend without one (the
#: analog drive) uses 'disabled', 'enabled' and 'fault' only.
STATES = ('not_ready', 'switch_on_disabled', 'ready_to_switch_on', 'switched_on',
          'operation_enabled', 'quick_stop_active', 'fault_reaction_active', 'fault',
          'disabled', 'enabled', 'unknown')
#: The states in which the drive follows a velocity command.
ENABLED_STATES = ('operation_enabled', 'enabled')


class DriveError(HisControlError, RuntimeError):
    """The drive cannot be used: not answering, wrong identity, in fault, a path missing or
    not writable, the bus down. The message says which and why."""


@dataclass(frozen=True)
class DriveIdentity:
    """Who answered at configure: a vendor/product/revision/serial (CANopen 0x1018) or the
    device paths of an analog drive, as text for the diagnostics."""

    description: str
    values: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class DriveFeedback:
    """The drive's latest report, in SI units.

    ``stamp_ns`` is when it was received (the caller's monotonic clock); ``current_a`` and
    ``torque_nm`` are None when the drive does not report them. ``problems`` lists what is
    wrong now (heartbeat lost, a PDO overdue, an EMCY, a fault), empty when healthy; the node
    stops the motor whenever it is not empty.
    """

    stamp_ns: int
    position_rad: float
    velocity_rad_s: float
    state: str
    current_a: float | None = None
    torque_nm: float | None = None
    problems: tuple[str, ...] = ()

    @property
    def enabled(self) -> bool:
        return self.state in ENABLED_STATES and not self.problems


class MotorDrive(Protocol):
    """One motor drive. Every method raises :class:`DriveError` (or ConfigError for a
    refused configuration) with the reason; none blocks longer than its ``timeout_s``."""

    def open(self, now_ns: int) -> DriveIdentity:
        """Open the bus or device and check the drive answers (identity, state)."""
        ...

    def enable(self, now_ns: int, timeout_s: float) -> None:
        """Bring the drive to following velocity commands (CiA 402: operation enabled),
        commanding speed 0 first."""
        ...

    def set_velocity(self, rad_s: float, now_ns: int) -> None:
        """Command the motor's speed (rad/s at the shaft); the caller has limited it."""
        ...

    def quick_stop(self, now_ns: int) -> None:
        """Stop the motor now (CiA 402 quick stop; an analog drive: 0 V, then disable)."""
        ...

    def disable(self, now_ns: int) -> None:
        """Remove power from the motor (CiA 402: to switch on disabled; analog: enable low)."""
        ...

    def fault_reset(self, now_ns: int, timeout_s: float) -> None:
        """Clear a latched drive fault on request (CiA 402: controlword bit 7)."""
        ...

    def poll(self, now_ns: int) -> DriveFeedback:
        """Take in what the drive sent and return its latest feedback, with ``problems`` for
        anything overdue at ``now_ns``."""
        ...

    def set_listener(self, listener: Callable[[], None] | None) -> None:
        """``listener`` is called, from the drive's own thread, when a new feedback set has
        arrived (then :meth:`poll` returns it); a drive that is only polled never calls it."""
        ...

    def close(self) -> None:
        """Release the bus or device (after disable); safe to call twice."""
        ...
