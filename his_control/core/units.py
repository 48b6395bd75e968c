"""Unit constants shared by every module (SI on every topic, REP 103)."""
from __future__ import annotations

from typing import Any

#: nanoseconds per second: stamps and clocks are integer nanoseconds
NS = 1_000_000_000


def stamp_ns(stamp: Any) -> int:
    """A ``builtin_interfaces/Time`` (a message's, or one decoded from a bag: anything with
    ``sec`` and ``nanosec``) as integer nanoseconds."""
    return int(stamp.sec) * NS + int(stamp.nanosec)
