"""The LVDT driver's diagnostics: measured sample rate and the ``/diagnostics`` summary."""
from __future__ import annotations

from collections import deque
from typing import Any

from his_control.core.units import NS
from his_control.core.errors import ConfigError
from his_control.core.lvdt.checks import TRANSIENT_FAULTS, LvdtChecker
from his_control.core.lvdt.params import LvdtDriverParams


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


def diagnostic_summary(checker: LvdtChecker, rate_hz: float) -> tuple[str, str, dict[str, Any]]:
    """Level (``'OK'``, ``'WARN'``, ``'ERROR'``), message and values for ``/diagnostics``."""
    p = checker.params
    state = checker.state
    if state == 'ok':
        level, message = 'OK', 'ok'
    elif state == 'startup' and checker.received == 0:
        level, message = (('ERROR', f'no reading since start (over {p.dropout_timeout_s} s)')
                          if checker.silent else ('WARN', 'waiting for readings'))
    elif state == 'startup':
        level = 'WARN'
        message = f'starting: publishing after {checker.recovery_left} more sane readings'
    elif checker.active:
        level = 'WARN' if state in TRANSIENT_FAULTS else 'ERROR'
        message = f'{state}: {_fault_text(state, p)}; not publishing'
    else:
        level = 'WARN'
        message = (f'recovering from {state}: publishing after {checker.recovery_left} more '
                   'sane readings')
    values: dict[str, Any] = {
        'state': state,
        'samples_received': checker.received,
        'samples_published': checker.published,
        'sample_rate_measured_hz': f'{rate_hz:.1f}',
        'last_voltage_v': 'none' if checker.last_volts is None else f'{checker.last_volts:.6g}',
        'last_displacement_m': 'none' if checker.last_z_m is None else f'{checker.last_z_m:.6g}',
    }
    values.update({f'faults_{f}': n for f, n in checker.counts.items()})
    return level, message, values


def _fault_text(fault: str, p: LvdtDriverParams) -> str:
    return {
        'time_backwards': 'sample time went backwards',
        'nan': 'reading is NaN',
        'inf': 'reading is infinite',
        'out_of_stroke': f'reading beyond +/-{p.stroke_m} m or +/-'
                         f'{p.calibration.full_scale_v} V',
        'spike': f'jump above {p.spike_threshold_m} m between readings',
        'stuck': f'no change above {p.stuck_tolerance_m} m for {p.stuck_time_s} s',
        'dropout': f'no reading for {p.dropout_timeout_s} s',
    }[fault]
