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
