"""The LVDT driver's diagnostics: measured sample rate and the ``/diagnostics`` summary."""
from __future__ import annotations

from typing import Any

from his_control.core.lvdt.checks import TRANSIENT_FAULTS, LvdtChecker
from his_control.core.lvdt.params import LvdtDriverParams
from his_control.core.sample_checks import RateMeter, summary_level

__all__ = ['RateMeter', 'diagnostic_summary']


def diagnostic_summary(checker: LvdtChecker, rate_hz: float) -> tuple[str, str, dict[str, Any]]:
    """Level (``'OK'``, ``'WARN'``, ``'ERROR'``), message and values for ``/diagnostics``."""
    p = checker.params
    level, message = summary_level(checker, lambda fault: _fault_text(fault, p),
                                   TRANSIENT_FAULTS)
    values: dict[str, Any] = {
        'state': checker.state,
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
