"""Unit constants shared by every module (SI on every topic, REP 103)."""
from __future__ import annotations

from typing import Any

#: nanoseconds per second: stamps and clocks are integer nanoseconds
NS = 1_000_000_000


def stamp_ns(stamp: Any) -> int:
    """A ``builtin_interfaces/Time`` (a message's, or one decoded from a bag: anything with
    ``sec`` and ``nanosec``) as integer nanoseconds."""
    return int(stamp.sec) * NS + int(stamp.nanosec)


def grid_instant(t_ns: int, period_ns: int) -> int:
    """The instant of the sampling grid (the multiples of ``period_ns``) nearest ``t_ns``."""
    return (t_ns + period_ns // 2) // period_ns * period_ns


def next_grid_instant(t_ns: int, period_ns: int) -> int:
    """The first instant of the sampling grid after ``t_ns``."""
    return (t_ns // period_ns + 1) * period_ns
