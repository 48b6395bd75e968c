"""The roll actuator's own rules (node ``roll_actuator``): the moment command to a DAC voltage,
whatever the sweep or the drop test sends, and the load cell's limits.

Pure: time comes in as integer nanoseconds. ``roll_actuator`` offers every moment command
it receives (:meth:`MomentGuard.offer`) and asks, per command and per tick, what to write
(:meth:`MomentGuard.decide`). In this order:

* ``inactive``: the node is not active (or stopped for a fault): 0;
* ``estop``: the e-stop is latched (by its topic or a request; cleared only by
  :meth:`MomentGuard.reset_estop`, refused while the topic still asserts it): 0;
* ``timeout``: no accepted command within ``command_timeout_s`` (from the command's stamp or
  its receipt on the node clock, whichever is earlier, as :class:`CommandGate` holds it, and
  from its receipt on the steady clock too: a stalled node clock never holds a command): 0.
  Non-finite, unstamped, future-stamped, stale or out-of-order commands are refused and
  counted by the gate, never written;
* ``clamped``: ``|moment|`` above ``max_moment_nm`` is clamped (each such command counted);
* ``ok``: the command as given.

The voltage is ``zero_offset_v + moment / nm_per_v`` (:class:`LinearScale`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from his_control.core.command_gate import HeldCommand
from his_control.core.errors import ConfigError
from his_control.core.params import Params, nested, param
from his_control.core.sample_checks import CheckLimits, LinearScale, check_range_readable

#: Why the moment written is what it is.
REASONS = ('ok', 'clamped', 'timeout', 'estop', 'inactive')


@dataclass(frozen=True)
class DacParams(Params):
    """The DAC channel the actuator's command input is wired to."""

    device_dir: str = param('/sys/bus/iio/devices/iio:device0', 'sysfs folder of the DAC')
    channel: int = param(1, 'K in out_voltage<K>_raw', lo=0, hi=255)
    bits: int = param(16, 'the DAC\'s code width', lo=1, hi=32)
    signed: bool = param(False, 'two\'s complement codes (false: offset binary per the '
                         'channel\'s offset file)')
    min_v: float = param(-10.0, 'the actuator input\'s range: lowest voltage written',
                         lo=-100.0, hi=100.0)
    max_v: float = param(10.0, 'the actuator input\'s range: highest voltage written',
                         lo=-100.0, hi=100.0)

    def check(self) -> None:
        if not self.min_v < self.max_v:
            raise ConfigError(f'dac.min_v={self.min_v} must be below dac.max_v={self.max_v}')


@dataclass(frozen=True)
class EnableParams(Params):
    """The actuator amplifier's enable input: a 0/1 file (sysfs GPIO ``value``), optional."""

    path: str = param('', 'the enable line\'s value file (empty: no enable line)')
    active_low: bool = param(False, 'the line enables the amplifier at 0')


@dataclass(frozen=True)
class LoadCellParams(Params):
    """The load cell in the actuator's rod: the moment it applies, read on an ADC channel."""

    enabled: bool = param(True, 'read the load cell and publish disturbance/measured',
                          read_only=True)
    device_dir: str = param('/sys/bus/iio/devices/iio:device0', 'sysfs folder of the ADC',
                            read_only=True)
    channel: int = param(4, 'K in in_voltage<K>_raw', lo=0, hi=255, read_only=True)
    sample_rate_hz: float = param(200.0, 'read at this rate on the node clock', lo=1.0,
                                  hi=10000.0, read_only=True)
    nm_per_v: float = param(100.0, 'calibration: N*m per volt (negative for an inverted '
                            'cell)', lo=-1e6, hi=1e6)
    offset_v: float = param(0.0, 'calibration: the output at zero moment', lo=-100.0,
                            hi=100.0)
    range_nm: float = param(1000.0, 'beyond +/- this: below_range / above_range (the cell\'s '
                            'rating)', lo=0.0, lo_open=True, hi=1e7)
    full_scale_v: float = param(10.5, 'ADC input range +/-: a reading beyond is out of range',
                                lo=0.0, lo_open=True, hi=1000.0)
    dropout_timeout_s: float = param(0.2, 'no reading for this long: dropout', lo=1e-3,
                                     hi=60.0)
    recovery_samples: int = param(2, 'sane readings withheld after a fault (and at start)',
                                  lo=0, hi=100000)

    def check(self) -> None:
        if self.nm_per_v == 0.0:
            raise ConfigError('load_cell.nm_per_v=0.0: a calibration needs a non-zero gain')
        if self.dropout_timeout_s < 2.0 / self.sample_rate_hz:
            raise ConfigError(f'load_cell.dropout_timeout_s={self.dropout_timeout_s} is '
                              f'shorter than two sample periods at {self.sample_rate_hz} Hz')
        check_range_readable(self.scale(), -self.range_nm, self.range_nm, self.full_scale_v,
                             'load_cell.range_nm')

    def scale(self) -> LinearScale:
        return LinearScale(self.nm_per_v, self.offset_v)

    def limits(self) -> CheckLimits:
        # A held moment reads constant, and a drop is a step: no stuck, no spike check.
        return CheckLimits(lo=-self.range_nm, hi=self.range_nm, full_scale_v=self.full_scale_v,
                           spike_threshold=math.inf, stuck_tolerance=0.0,
                           stuck_time_s=math.inf, dropout_timeout_s=self.dropout_timeout_s,
                           recovery_samples=self.recovery_samples)


@dataclass(frozen=True)
class RollActuatorParams(Params):
    """Everything ``roll_actuator`` is configured by. Calibrations match the simulated rig
    (config/sim_rig.yaml ``devices``: 100 N*m per volt for the command and the load cell)."""

    autostart: bool = param(False, 'configure and activate at start (the actuator follows '
                            'the first command)', read_only=True)
    control_rate_hz: float = param(200.0, 'the command timeout is checked and the DAC '
                                   'refreshed at this rate (steady clock)', lo=1.0, hi=5000.0,
                                   read_only=True)
    command_timeout_s: float = param(0.1, 'no accepted moment command for this long: 0 V '
                                     '(zero moment)', lo=1e-3, hi=10.0)
    future_stamp_tolerance_s: float = param(0.02, 'a command stamped more than this ahead of '
                                            'the node clock is refused (counted)', lo=0.0,
                                            hi=1.0)
    max_moment_nm: float = param(100.0, 'the moment written never exceeds this (clamped, '
                                 'counted)', lo=0.0, lo_open=True, hi=1e6)
    nm_per_v: float = param(100.0, 'calibration of the command input: N*m per volt '
                            '(negative for an inverted input)', lo=-1e6, hi=1e6)
    zero_offset_v: float = param(0.0, 'the voltage that commands zero moment', lo=-100.0,
                                 hi=100.0)
    stop_ramp_s: float = param(0.1, 'on deactivate, error, shutdown and Ctrl-C the moment '
                               'ramps linearly to 0 over this (0: a step), then the output '
                               'is released', lo=0.0, hi=5.0)
    dac: DacParams = nested(DacParams, read_only=True)
    enable: EnableParams = nested(EnableParams, read_only=True)
    load_cell: LoadCellParams = nested(LoadCellParams)

    def check(self) -> None:
        if self.nm_per_v == 0.0:
            raise ConfigError('nm_per_v=0.0: a calibration needs a non-zero gain')
        d = self.dac
        if not d.min_v <= self.zero_offset_v <= d.max_v:
            raise ConfigError(f'zero_offset_v={self.zero_offset_v} is outside the DAC range '
                              f'{d.min_v}..{d.max_v} V')
        for m in (-self.max_moment_nm, self.max_moment_nm):
            v = self.scale().to_v(m)
            if not d.min_v <= v <= d.max_v:
                raise ConfigError(f'max_moment_nm={self.max_moment_nm}: {m:g} N*m needs '
                                  f'{v:.6g} V, outside the DAC range {d.min_v}..{d.max_v} V')

    def scale(self) -> LinearScale:
        return LinearScale(self.nm_per_v, self.zero_offset_v)


@dataclass(frozen=True)
class MomentDecision:
    """What to write, and why."""

    moment_nm: float
    reason: str             # one of REASONS
    requested_nm: float     # the command in force before the limit (0 when stopped)

    @property
    def stopped(self) -> bool:
        return self.reason in ('timeout', 'estop', 'inactive')


class MomentGuard(HeldCommand):
    """The moment command in force, the e-stop latch and the counts (:class:`HeldCommand`,
    as the motor drive's guard), and the actuator's rules."""

    def __init__(self, params: RollActuatorParams) -> None:
        super().__init__(params.command_timeout_s, params.future_stamp_tolerance_s,
                         params.max_moment_nm, REASONS)
        self.params = params

    def set_params(self, params: RollActuatorParams) -> None:
        """New limits at run time: the counts stay, the command in force is forgotten."""
        self.params = params
        self.renew(params.command_timeout_s, params.future_stamp_tolerance_s,
                   params.max_moment_nm)

    def decide(self, now_ns: int, steady_ns: int, active: bool) -> MomentDecision:
        """The moment to write at ``now_ns`` (node clock) / ``steady_ns``; counted."""
        requested, fresh = self.requested(now_ns, steady_ns)
        if not active:
            return self._count(MomentDecision(0.0, 'inactive', 0.0))
        if self.estop_latched:
            return self._count(MomentDecision(0.0, 'estop', 0.0))
        if not fresh:
            return self._count(MomentDecision(0.0, 'timeout', 0.0))
        moment = self.clamp(requested)
        return self._count(MomentDecision(moment, 'clamped' if moment != requested else 'ok',
                                          requested))

    def volts(self, moment_nm: float) -> float:
        """The DAC voltage of a moment."""
        return self.params.scale().to_v(moment_nm)

    def _count(self, decision: MomentDecision) -> MomentDecision:
        self.count(decision.reason)
        return decision


def ramp_to_zero(moment_nm: float, ramp_s: float, step_s: float) -> list[float]:
    """The moments of a linear ramp from ``moment_nm`` to 0 over ``ramp_s`` in steps of
    ``step_s``, the last one 0 (just [0.0] for a step: ``ramp_s`` 0 or no moment)."""
    if not step_s > 0.0:
        raise ConfigError(f'step_s={step_s}: must be positive')
    n = int(math.ceil(ramp_s / step_s)) if ramp_s > 0.0 and moment_nm != 0.0 else 0
    return [moment_nm * (1.0 - (i + 1) / n) for i in range(n - 1)] + [0.0]


def load_cell_fault_text(fault: str, p: LoadCellParams, problem: str = '') -> str:
    """The load cell's fault in words, for ``/diagnostics``."""
    return {
        'time_backwards': 'sample time went backwards',
        'unreadable': f'the ADC gave no number ({problem or "unreadable"})',
        'nan': 'reading is NaN',
        'inf': 'reading is infinite',
        'below_range': f'reading below -{p.range_nm:g} N*m (or -{p.full_scale_v} V)',
        'above_range': f'reading above {p.range_nm:g} N*m (or {p.full_scale_v} V)',
        'spike': 'jump between readings',
        'stuck': 'no change',
        'dropout': f'no reading for {p.dropout_timeout_s} s',
    }[fault]
