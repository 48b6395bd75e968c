"""Rate checks with bounds, as ``diagnostic_updater``'s ``FrequencyStatus`` makes them.

A stream's events are counted; at each status (once a second) the rate over the last
``window`` statuses is events / window duration, judged against the band
``[min_hz * (1 - tolerance), max_hz * (1 + tolerance)]``: OK "desired frequency met", WARN
"frequency too low" or "frequency too high", ERROR "no events recorded" in a whole window
(ERROR only once a full window has passed: a node that has just started says OK meanwhile).
The values carry diagnostic_updater's keys, so the ROS tools that read its statuses read
these too. Time is the caller's (the node clock: rig time under ``use_sim_time``).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from his_control.core.errors import ConfigError
from his_control.core.params import Params, param
from his_control.core.units import NS


#: The status levels (diagnostic_msgs/DiagnosticStatus).
OK, WARN, ERROR = 0, 1, 2


@dataclass(frozen=True)
class RateCheckParams(Params):
    """The band a stream's rate must stay in (``min_hz`` = ``max_hz``: a target rate)."""

    min_hz: float = param(200.0, 'lowest acceptable rate, before the tolerance', lo=0.0,
                          hi=1e6)
    max_hz: float = param(200.0, 'highest acceptable rate, before the tolerance', lo=0.0,
                          hi=1e6)
    tolerance: float = param(0.1, 'the band is [min_hz (1 - tolerance), max_hz (1 + '
                             'tolerance)]', lo=0.0, hi=10.0)
    window: int = param(5, 'the rate is taken over this many status periods', lo=1, hi=100)

    def check(self) -> None:
        if self.max_hz < self.min_hz:
            raise ConfigError(f'rate check: max_hz {self.max_hz:g} is below min_hz '
                              f'{self.min_hz:g}')


@dataclass(frozen=True)
class RateStatus:
    """One judgement: level, message and diagnostic_updater's values."""

    level: int
    message: str
    values: dict[str, str]


class FrequencyStatus:
    """Counts a stream's events and judges their rate (module doc)."""

    def __init__(self, params: RateCheckParams) -> None:
        self.params = params
        self.total = 0
        self._count = 0
        self._history: deque[tuple[int, int]] = deque()   # (t_ns, count) at each status

    def set_params(self, params: RateCheckParams) -> None:
        """A new band (and window) from now on; the counts are kept."""
        self.params = params
        while len(self._history) > params.window + 1:
            self._history.popleft()

    def tick(self, n: int = 1) -> None:
        """``n`` events happened."""
        self._count += n
        self.total += n

    def clear(self, now_ns: int) -> None:
        """Start the window again at ``now_ns`` (the stream restarts, or the clock jumped)."""
        self._history.clear()
        self._history.append((now_ns, self._count))

    def check(self, now_ns: int) -> RateStatus:
        """The judgement at ``now_ns`` (call once per status)."""
        p = self.params
        if self._history and now_ns < self._history[-1][0]:
            self.clear(now_ns)                 # time went back (a rig reset, a new bag)
        self._history.append((now_ns, self._count))
        while len(self._history) > p.window + 1:
            self._history.popleft()
        t0, c0 = self._history[0]
        events = self._count - c0
        duration_s = (now_ns - t0) / NS
        full = len(self._history) == p.window + 1
        lo, hi = p.min_hz * (1 - p.tolerance), p.max_hz * (1 + p.tolerance)
        rate = events / duration_s if duration_s > 0 else 0.0
        values = {'Events in window': str(events), 'Events since startup': str(self.total),
                  'Duration of window (s)': f'{duration_s:.6f}',
                  'Actual frequency (Hz)': f'{rate:.6g}'}
        if p.min_hz == p.max_hz:
            values['Target frequency (Hz)'] = f'{p.min_hz:.6g}'
        values['Minimum acceptable frequency (Hz)'] = f'{lo:.6g}'
        values['Maximum acceptable frequency (Hz)'] = f'{hi:.6g}'
        if duration_s <= 0:
            return RateStatus(OK, 'no window yet', values)
        if events == 0:
            if full:
                return RateStatus(ERROR, 'no events recorded', values)
            return RateStatus(OK, 'no events yet', values)
        if rate < lo:
            return RateStatus(WARN, 'frequency too low', values)
        if rate > hi:
            return RateStatus(WARN, 'frequency too high', values)
        return RateStatus(OK, 'desired frequency met', values)
