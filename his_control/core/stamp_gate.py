"""One stamp gate for every node that acts on stamped input (rig, estimator, controller,
drivers): accept or refuse a message by its stamp and the receiver's clock, and count why.

Pure: stamps and the receiver's clock come in as integer nanoseconds. A stamp is refused when

* ``unstamped``: zero (no stamp at all);
* ``future``: more than ``future_tolerance_ns`` ahead of the receiver's clock (a publisher
  whose clock runs ahead, or a forged stamp: accepted, it would be held as the newest until
  the receiver's clock caught up and shut out every honest message meanwhile);
* ``stale``: older than ``max_age_ns`` at receipt (when an age bound is set);
* ``out_of_order``: older than the newest stamp accepted (when the gate is ``monotonic``).

An accepted stamp is *held from* ``min(stamp, now)``: a timeout that runs from the stamp never
lasts longer than it would from the receipt, however far within the tolerance the stamp is.
"""
from __future__ import annotations

from his_control.core.errors import ConfigError, SampleError
from his_control.core.units import NS


#: Why a stamp is refused, in the order of the checks.
REFUSALS = ('unstamped', 'future', 'stale', 'out_of_order')


class StampGate:
    """Accepts or refuses stamps (ns) against the receiver's clock; counts each refusal."""

    def __init__(self, future_tolerance_s: float, max_age_s: float | None = None,
                 monotonic: bool = False) -> None:
        """``future_tolerance_s`` >= 0; ``max_age_s`` > 0 or None (no age bound)."""
        if not future_tolerance_s >= 0.0:
            raise ConfigError(f'future_tolerance_s={future_tolerance_s}: must be >= 0')
        if max_age_s is not None and not max_age_s > 0.0:
            raise ConfigError(f'max_age_s={max_age_s}: must be > 0')
        self.future_tolerance_ns = int(round(future_tolerance_s * NS))
        self.max_age_ns = None if max_age_s is None else int(round(max_age_s * NS))
        self.monotonic = monotonic
        self.counts: dict[str, int] = {r: 0 for r in REFUSALS}
        self.accepted = 0
        self.newest_ns: int | None = None

    @property
    def refused(self) -> int:
        """Stamps refused, for any reason."""
        return sum(self.counts.values())

    def check(self, stamp_ns: int, now_ns: int) -> int:
        """Accept ``stamp_ns`` received at ``now_ns`` (the receiver's clock): the time it is
        held from, ``min(stamp, now)``; SampleError (counted by reason) when refused."""
        reason = self.reason(stamp_ns, now_ns)
        if reason is not None:
            self.counts[reason] += 1
            raise SampleError(self._text(reason, stamp_ns, now_ns))
        self.accepted += 1
        if self.newest_ns is None or stamp_ns > self.newest_ns:
            self.newest_ns = stamp_ns
        return min(stamp_ns, now_ns)

    def reason(self, stamp_ns: int, now_ns: int) -> str | None:
        """Why ``stamp_ns`` would be refused at ``now_ns`` (one of REFUSALS), None if not.

        Counts nothing and remembers nothing."""
        if stamp_ns <= 0:
            return 'unstamped'
        if stamp_ns - now_ns > self.future_tolerance_ns:
            return 'future'
        if self.max_age_ns is not None and now_ns - stamp_ns > self.max_age_ns:
            return 'stale'
        if self.monotonic and self.newest_ns is not None and stamp_ns < self.newest_ns:
            return 'out_of_order'
        return None

    def clear(self) -> None:
        """Forget the newest stamp (a reset); the counts stay."""
        self.newest_ns = None

    def _text(self, reason: str, stamp_ns: int, now_ns: int) -> str:
        if reason == 'unstamped':
            return 'unstamped (stamp 0)'
        if reason == 'future':
            return (f'stamped {(stamp_ns - now_ns) / NS:.3f} s ahead of the receiver\'s clock '
                    f'(tolerance {self.future_tolerance_ns / NS:g} s)')
        if reason == 'stale':
            return f'stale: {(now_ns - stamp_ns) / NS:.3f} s old'
        return 'older than the one in force'
