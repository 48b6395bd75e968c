"""Checks of one sensor's readings, whatever it measures: which may be published, which are
faults. The LVDT drivers (:class:`his_control.core.lvdt.checks.LvdtChecker`), the pressure
transducers and the roll actuator's load cell share them.

A reading is a voltage and the time it was sampled (integer nanoseconds, passed in: nothing
here reads a clock), calibrated into the sensor's unit by a function given to the checker
(:class:`LinearScale` for a linear sensor). Fault classes, checked in this order:

``time_backwards``
    the sample time is earlier than the previous one (a clock jump, a reordered message).
``unreadable``
    the device gave no number (a missing or garbled file): :meth:`SampleChecker.unreadable`.
``nan``, ``inf``
    the voltage is not a finite number.
below / above the range (named by :class:`CheckLimits`: ``below_range``/``above_range``,
the LVDT's ``out_of_stroke`` for both)
    ``|v| > full_scale_v`` (the ADC cannot read that) or the value outside ``lo..hi``.
``spike``
    the value jumps by more than ``spike_threshold`` from the previous reading *and* from the
    last sane one (an isolated outlier; a genuine level change passes the recovery).
``stuck``
    no change bigger than ``stuck_tolerance`` for ``stuck_time_s``.
``dropout``
    no reading at all for ``dropout_timeout_s`` (found by :meth:`SampleChecker.poll`).

A fault stops publishing. After it (and at start) the next ``recovery_samples`` sane readings
are withheld and publishing resumes with the one after. ``math.inf`` as the spike threshold
or the stuck time switches that check off.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

from his_control.core.errors import ConfigError
from his_control.core.units import NS

#: Every fault class of a sensor read through a device, in the order of the checks.
FAULTS = ('time_backwards', 'unreadable', 'nan', 'inf', 'below_range', 'above_range', 'spike',
          'stuck', 'dropout')
#: Faults that are dropped readings of a sensor that otherwise works: a warning, not an error.
TRANSIENT_FAULTS = ('spike', 'time_backwards')


@dataclass(frozen=True)
class LinearScale:
    """A linear sensor or actuator: ``value = gain (v - offset_v)``, ``v = value / gain +
    offset_v`` (``offset_v``: the voltage at zero)."""

    gain: float
    offset_v: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain) and self.gain != 0.0 and math.isfinite(self.offset_v)):
            raise ConfigError(f'linear scale gain {self.gain}, offset {self.offset_v} V: needs '
                              'a finite non-zero gain and a finite offset')

    def to_value(self, volts: float) -> float:
        return self.gain * (volts - self.offset_v)

    def to_v(self, value: float) -> float:
        return value / self.gain + self.offset_v


@dataclass(frozen=True)
class CheckLimits:
    """What a :class:`SampleChecker` accepts, in the sensor's unit (value) and volts."""

    lo: float
    hi: float
    full_scale_v: float
    spike_threshold: float
    stuck_tolerance: float
    stuck_time_s: float
    dropout_timeout_s: float
    recovery_samples: int
    below: str = 'below_range'
    above: str = 'above_range'

    def __post_init__(self) -> None:
        if not self.lo < self.hi:
            raise ConfigError(f'range {self.lo}..{self.hi}: needs lo < hi')
        if not (self.full_scale_v > 0.0 and self.spike_threshold > 0.0
                and self.stuck_tolerance >= 0.0 and self.stuck_time_s > 0.0
                and self.dropout_timeout_s > 0.0 and self.recovery_samples >= 0):
            raise ConfigError(f'check limits {self}: full scale, spike threshold, stuck time '
                              'and dropout timeout must be positive')


@dataclass(frozen=True)
class SampleVerdict:
    """What became of one reading: ``status`` ``'ok'`` (publish ``value``), ``'withheld'``
    (sane, the sensor still recovering or starting) or the reading's fault class.
    ``value`` is set only when ``status`` is ``'ok'``: finite and in range."""

    status: str
    value: float | None = None

    @property
    def ok(self) -> bool:
        """True when the reading is to be published."""
        return self.status == 'ok'


class SampleChecker:
    """Classifies the readings of one sensor and decides what may be published.

    ``state`` is ``'startup'`` until the first readings have passed the recovery, ``'ok'``
    while publishing, else the fault class that stopped publishing; ``active`` says whether
    that fault is still present (False while recovering). ``counts`` has one counter per
    fault class in ``faults``: readings rejected, and for ``dropout`` the episodes (a dropout
    needs a reading before it; ``silent`` says that none has come for the timeout).
    """

    def __init__(self, limits: CheckLimits, to_value: Callable[[float], float], start_ns: int,
                 faults: tuple[str, ...] = FAULTS) -> None:
        """Start with no reading; ``start_ns`` is where the first dropout wait begins."""
        self.faults = faults
        self.counts: dict[str, int] = {f: 0 for f in faults}
        self.received = 0
        self.published = 0
        self.last_volts: float | None = None
        self.last_value: float | None = None
        self.last_problem = ''
        self._last_rx_ns = int(start_ns)
        self._last_stamp_ns: int | None = None
        self._in_dropout = False
        self.silent = False
        self.set_limits(limits, to_value)

    def set_limits(self, limits: CheckLimits, to_value: Callable[[float], float]) -> None:
        """Take new limits and calibration; the reading history restarts."""
        for name in (limits.below, limits.above):
            if name not in self.faults:
                raise ConfigError(f'fault class {name!r} is not one of {self.faults}')
        self.limits = limits
        self.to_value = to_value
        self._stuck_ns = (int(round(limits.stuck_time_s * NS))
                          if math.isfinite(limits.stuck_time_s) else None)
        self._dropout_ns = int(round(limits.dropout_timeout_s * NS))
        self._forget()
        self.state = 'startup'
        self.active = False
        self.recovery_left = limits.recovery_samples

    def _forget(self) -> None:
        self._prev: float | None = None       # the previous reading in range, whatever it was
        self._good: float | None = None       # the last sane reading
        self._anchor: float | None = None     # start of the current run without change
        self._anchor_ns = 0

    @property
    def fault(self) -> str | None:
        """The fault class that stopped publishing (None while publishing or starting)."""
        return self.state if self.state in self.faults else None

    def _arrived(self, stamp_ns: int, received_ns: int | None) -> bool:
        """Note an arrival; False when its time went backwards (then rejected)."""
        self.received += 1
        self._last_rx_ns = stamp_ns if received_ns is None else int(received_ns)
        self._in_dropout = False
        self.silent = False
        if self._last_stamp_ns is not None and stamp_ns < self._last_stamp_ns:
            # Adopt the new time line: the readings after a clock jump are compared with it.
            self._last_stamp_ns = stamp_ns
            self._anchor = None
            return False
        self._last_stamp_ns = stamp_ns
        return True

    def unreadable(self, reason: str, stamp_ns: int,
                   received_ns: int | None = None) -> SampleVerdict:
        """The device was asked at ``stamp_ns`` and gave no number (``reason``): a fault."""
        if 'unreadable' not in self.faults:
            raise ConfigError('this sensor has no unreadable fault class')
        self.last_problem = reason
        if not self._arrived(int(stamp_ns), received_ns):
            return self._reject('time_backwards')
        self.last_volts = None
        return self._reject('unreadable')

    def update(self, volts: float, stamp_ns: int,
               received_ns: int | None = None) -> SampleVerdict:
        """Check one reading: ``volts`` (V) sampled at ``stamp_ns``.

        ``received_ns`` is when it arrived on the clock :meth:`poll` is called with (the
        sample time if not given): sample stamps may come from another clock.
        """
        stamp_ns = int(stamp_ns)
        arrived = self._arrived(stamp_ns, received_ns)
        self.last_volts = volts
        if not arrived:
            return self._reject('time_backwards')
        if math.isnan(volts):
            return self._reject('nan')
        if math.isinf(volts):
            return self._reject('inf')
        lim = self.limits
        if abs(volts) > lim.full_scale_v:
            return self._reject(lim.below if self.to_value(volts) < lim.lo else lim.above)
        z = self.to_value(volts)
        if not lim.lo <= z <= lim.hi:
            return self._reject(lim.below if z < lim.lo else lim.above)
        refs = [r for r in (self._prev, self._good) if r is not None]
        self._prev = z
        if refs and all(abs(z - r) > lim.spike_threshold for r in refs):
            return self._reject('spike')
        if self._anchor is None or abs(z - self._anchor) > lim.stuck_tolerance:
            self._anchor, self._anchor_ns = z, stamp_ns
        elif self._stuck_ns is not None and stamp_ns - self._anchor_ns >= self._stuck_ns:
            return self._reject('stuck')
        self._good = z
        self.last_value = z
        self.last_problem = ''
        self.active = False
        if self.state != 'ok':
            if self.recovery_left > 0:
                self.recovery_left -= 1
                return SampleVerdict('withheld')
            self.state = 'ok'
        self.published += 1
        return SampleVerdict('ok', z)

    def poll(self, now_ns: int) -> str | None:
        """Check for a dropout at ``now_ns``: ``'dropout'`` while no reading came for too long."""
        if int(now_ns) - self._last_rx_ns <= self._dropout_ns:
            return None
        if self.received == 0:
            # Nothing ever came (a source not started yet, or a wrong one): reported as such
            # by the diagnostics, not counted as a dropout of a sensor that worked.
            self.silent = True
            return None
        if not self._in_dropout:
            self._in_dropout = True
            self.counts['dropout'] += 1
            self._enter('dropout')
            # The sensor's quantity moved unseen: the history says nothing about the next.
            self._forget()
        return 'dropout'

    def _reject(self, fault: str) -> SampleVerdict:
        self.counts[fault] += 1
        self._enter(fault)
        return SampleVerdict(fault)

    def _enter(self, fault: str) -> None:
        self.state = fault
        self.active = True
        self.recovery_left = self.limits.recovery_samples


def summary_level(checker: SampleChecker, fault_text: Callable[[str], str],
                  transient: tuple[str, ...] = TRANSIENT_FAULTS) -> tuple[str, str]:
    """Level (``'OK'``, ``'WARN'``, ``'ERROR'``) and message for ``/diagnostics``."""
    state = checker.state
    if state == 'ok':
        return 'OK', 'ok'
    if state == 'startup' and checker.received == 0:
        return (('ERROR', f'no reading since start (over {checker.limits.dropout_timeout_s} s)')
                if checker.silent else ('WARN', 'waiting for readings'))
    if state == 'startup':
        return 'WARN', f'starting: publishing after {checker.recovery_left} more sane readings'
    if checker.active:
        level = 'WARN' if state in transient else 'ERROR'
        return level, f'{state}: {fault_text(state)}; not publishing'
    return 'WARN', (f'recovering from {state}: publishing after {checker.recovery_left} more '
                    'sane readings')


def sensor_values(checker: SampleChecker, rate_hz: float, unit: str) -> dict[str, Any]:
    """The figures of a sensor's ``/diagnostics`` status (``unit``: ``pa``, ``nm``, ...)."""
    values: dict[str, Any] = {
        'state': checker.state,
        'samples_received': checker.received,
        'samples_published': checker.published,
        'sample_rate_measured_hz': f'{rate_hz:.1f}',
        'last_voltage_v': 'none' if checker.last_volts is None else f'{checker.last_volts:.6g}',
        f'last_value_{unit}': 'none' if checker.last_value is None
        else f'{checker.last_value:.6g}',
        'last_problem': checker.last_problem or 'none',
    }
    values.update({f'faults_{f}': n for f, n in checker.counts.items()})
    return values


class RateMeter:
    """Readings per second over a sliding window of arrival times (ns)."""

    def __init__(self, window_s: float = 1.0) -> None:
        if not window_s > 0.0:
            raise ConfigError(f'window_s={window_s}: must be positive')
        self.window_ns = int(window_s * NS)
        self._times: deque[int] = deque()

    def add(self, t_ns: int) -> None:
        """Count one reading that arrived at ``t_ns``."""
        self._times.append(int(t_ns))
        self._drop_before(int(t_ns) - self.window_ns)

    def rate_hz(self, now_ns: int) -> float:
        """Readings per second in the window ending at ``now_ns``."""
        self._drop_before(int(now_ns) - self.window_ns)
        return len(self._times) * NS / self.window_ns

    def _drop_before(self, t_ns: int) -> None:
        while self._times and self._times[0] <= t_ns:
            self._times.popleft()


def check_range_readable(scale: LinearScale, lo: float, hi: float, full_scale_v: float,
                         what: str) -> None:
    """ConfigError when a value at the ends of ``lo..hi`` needs more than ``full_scale_v``:
    the ADC could never read the whole range (a calibration or a range that is wrong)."""
    for value in (lo, hi):
        v = scale.to_v(value)
        if not abs(v) <= full_scale_v:
            raise ConfigError(f'{what}: {value:g} needs {v:.6g} V, beyond '
                              f'+/-full_scale_v={full_scale_v} V with this calibration')
