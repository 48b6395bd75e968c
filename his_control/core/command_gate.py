"""The shared command gate: the last good stamped command, held until it times out.

Used wherever a stamped set-point drives hardware: the simulated rig's motor speed and roll
moment inputs, and a real motor-drive node alike.
"""
from __future__ import annotations

import math

from his_control.core.errors import SampleError
from his_control.core.stamp_gate import StampGate
from his_control.core.units import NS


class CommandGate:
    """Holds the last good command; refuses non-finite, unstamped, future, stale or
    out-of-order ones (:class:`StampGate`); times out to zero.

    A command is in force from ``min(stamp, receipt)`` for ``timeout_s``: one stamped ahead
    (within the gate's tolerance) is never held longer than the timeout after its receipt.
    """

    def __init__(self, timeout_s: float, future_tolerance_s: float = 0.02) -> None:
        self.timeout_ns = int(timeout_s * NS)
        self.gate = StampGate(future_tolerance_s, max_age_s=timeout_s, monotonic=True)
        self.value = 0.0
        self.stamp_ns: int | None = None      # the stamp of the command in force
        self.held_from_ns: int | None = None  # its timeout runs from here
        self.non_finite = 0
        self.timed_out = False

    @property
    def rejected(self) -> int:
        """Commands refused, for any reason."""
        return self.non_finite + self.gate.refused

    @property
    def counts(self) -> dict[str, int]:
        """Refusals by reason: ``non_finite`` and the stamp gate's."""
        return {'non_finite': self.non_finite, **self.gate.counts}

    def offer(self, value: float, stamp_ns: int, now_ns: int) -> None:
        """Accept ``value`` stamped ``stamp_ns`` at ``now_ns``, or raise SampleError."""
        if not math.isfinite(value):
            self.non_finite += 1
            raise SampleError(f'non-finite value {value}')
        held_from = self.gate.check(stamp_ns, now_ns)
        self.value = value
        self.stamp_ns = stamp_ns
        self.held_from_ns = held_from

    def current(self, now_ns: int) -> float:
        """The command in force at ``now_ns``: zero once it is older than the timeout."""
        if self.held_from_ns is None or now_ns - self.held_from_ns > self.timeout_ns:
            self.timed_out = self.held_from_ns is not None
            return 0.0
        self.timed_out = False
        return self.value

    def clear(self) -> None:
        """Forget the command in force (reset)."""
        self.value = 0.0
        self.stamp_ns = None
        self.held_from_ns = None
        self.gate.clear()
        self.timed_out = False


class HeldCommand:
    """The command in force at an output node (a motor drive, the roll actuator), its e-stop
    latch and its counts: what such a node's guard has in common; the guard decides.

    A command is fresh while :class:`CommandGate` holds it (from its stamp or its receipt on
    the node clock, whichever is earlier, for ``timeout_s``) and it was received less than
    ``timeout_s`` ago on the steady clock too: a node clock that stalls (sim time without
    ``/clock``) never holds a command. The e-stop is latched by its input (a topic: true
    asserts it) or a request, and cleared only by :meth:`reset_estop`, refused while the
    input is still asserted; a reset, like an activation, forgets the command in force.
    """

    def __init__(self, timeout_s: float, future_tolerance_s: float, limit: float,
                 reasons: tuple[str, ...]) -> None:
        self.gate = CommandGate(timeout_s, future_tolerance_s)
        self.timeout_s = timeout_s
        self.limit = limit
        self._received_steady_ns: int | None = None
        self.estop_latched = False
        self.estop_reason = ''
        self.estop_input = False          # the e-stop input (topic) is asserted now
        self.counts: dict[str, int] = {r: 0 for r in reasons}   # decisions, by reason
        self.clamps = 0                   # commands received above the limit
        self.accepted = 0

    def renew(self, timeout_s: float, future_tolerance_s: float, limit: float) -> None:
        """New limits at run time: the counts stay, the command in force is forgotten (the
        next fresh one acts, under the new limits)."""
        old = self.gate
        self.gate = CommandGate(timeout_s, future_tolerance_s)
        self.gate.non_finite = old.non_finite
        self.gate.gate.counts, self.gate.gate.accepted = old.gate.counts, old.gate.accepted
        self.timeout_s, self.limit = timeout_s, limit
        self._received_steady_ns = None

    # --- commands -------------------------------------------------------------------------
    def offer(self, value: float, stamp_ns: int, now_ns: int, steady_ns: int) -> None:
        """A received command (its stamp, the node clock and the steady clock at receipt);
        SampleError, counted by the gate, when refused."""
        self.gate.offer(value, stamp_ns, now_ns)
        self._received_steady_ns = steady_ns
        self.accepted += 1
        if abs(value) > self.limit:
            self.clamps += 1

    def clear_command(self) -> None:
        """Forget the command in force: only a command received after this acts."""
        self.gate.clear()
        self._received_steady_ns = None

    def command_age_s(self, steady_ns: int) -> float | None:
        """Seconds since the last accepted command was received (steady clock), or None."""
        if self._received_steady_ns is None:
            return None
        return (steady_ns - self._received_steady_ns) / NS

    def requested(self, now_ns: int, steady_ns: int) -> tuple[float, bool]:
        """The command in force at ``now_ns`` and whether it is fresh (see the class)."""
        value = self.gate.current(now_ns)
        age = self.command_age_s(steady_ns)
        fresh = self.gate.held_from_ns is not None and not self.gate.timed_out and \
            age is not None and age <= self.timeout_s
        return value, fresh

    def clamp(self, value: float) -> float:
        """``value`` limited to +-``limit``."""
        return min(max(value, -self.limit), self.limit)

    # --- e-stop ---------------------------------------------------------------------------
    def estop_asserted(self, asserted: bool, source: str) -> None:
        """The e-stop input's state: asserted latches the e-stop (named by ``source``)."""
        self.estop_input = asserted
        if asserted:
            self.latch_estop(source)

    def latch_estop(self, source: str) -> None:
        """Latch the e-stop (a request, or the input); the first reason is kept."""
        if not self.estop_latched:
            self.estop_latched = True
            self.estop_reason = source

    def reset_estop(self) -> tuple[bool, str]:
        """Clear the latch unless the input is still asserted: (done, why). Forgets the
        command in force: the output acts again on the next fresh command only."""
        if self.estop_input:
            return False, 'e-stop input still asserted: release it first'
        was = self.estop_latched
        self.estop_latched = False
        self.estop_reason = ''
        self.clear_command()
        return True, 'e-stop reset' if was else 'e-stop was not latched'

    def count(self, reason: str) -> None:
        self.counts[reason] += 1
