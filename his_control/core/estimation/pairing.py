"""Left/right LVDT samples paired by stamp: the two displacements a roll measurement needs."""
from __future__ import annotations

import math
from dataclasses import dataclass

from his_control.core.errors import SampleError

SIDES = ('left', 'right')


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
