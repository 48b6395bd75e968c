"""The HIS circuit pressure transducers P1 and P2 (node ``pressure_sensors``): parameters,
calibration and checks, on the shared :mod:`his_control.core.sample_checks`.

Each channel is linear: ``p = pa_per_v (v - offset_v)`` (Pa, gauge as the transducer reads).
A reading is published only inside ``min_pa..max_pa`` (the transducer's range) and within
the ADC's ``+/- full_scale_v``; below is ``below_range``, above ``above_range``. The
defaults match the simulated rig (config/sim_rig.yaml ``devices.pressure_pa_per_v``: 0-10 V
for 0-1 MPa; 0.2 MPa precharge).
"""
from __future__ import annotations

from dataclasses import dataclass

from his_control.core.errors import ConfigError
from his_control.core.params import Params, nested, param
from his_control.core.sample_checks import (CheckLimits, LinearScale, SampleChecker,
                                            check_range_readable)

#: The two circuits, their topics' last part and frame ids.
CIRCUITS = ('p1', 'p2')
FRAMES = {'p1': 'his_circuit_p1', 'p2': 'his_circuit_p2'}


@dataclass(frozen=True)
class PressureChannelParams(Params):
    """One transducer: its ADC channel and linear calibration."""

    channel: int = param(2, 'K in in_voltage<K>_raw of the ADC', lo=0, hi=255, read_only=True)
    pa_per_v: float = param(1.0e5, 'calibration: Pa per volt (negative for an inverted '
                            'output)', lo=-1e10, hi=1e10)
    offset_v: float = param(0.0, 'calibration: the transducer\'s output at 0 Pa',
                            lo=-100.0, hi=100.0)

    def check(self) -> None:
        if self.pa_per_v == 0.0:
            raise ConfigError('pa_per_v=0.0: a calibration needs a non-zero gain')

    def scale(self) -> LinearScale:
        return LinearScale(self.pa_per_v, self.offset_v)


@dataclass(frozen=True)
class PressureChannel2Params(PressureChannelParams):
    """P2: the same, on the next channel."""

    channel: int = param(3, 'K in in_voltage<K>_raw of the ADC', lo=0, hi=255, read_only=True)


@dataclass(frozen=True)
class PressureIioParams(Params):
    """The ADC both transducers are wired to."""

    device_dir: str = param('/sys/bus/iio/devices/iio:device0', 'sysfs folder of the ADC '
                            '(opened again at each sample while it cannot be read)')


@dataclass(frozen=True)
class PressureSensorsParams(Params):
    """Everything ``pressure_sensors`` is configured by.

    Choosing ``spike_threshold_pa``: the circuit pressure moves at most by the roll and the
    actuator in one sample period: 5.9e5 Pa/rad x 1 rad/s and 1630 N*m/m x 0.25 m/s /
    8e-4 m^3 = 5.1e5 Pa/s, so at 200 Hz about 6 kPa per sample; 50 kPa leaves a margin of 8.
    ``stuck_tolerance_pa`` below one ADC code (31 Pa at 1e5 Pa/V and 0.3125 mV) so that any
    change of code is a change: a live transducer shows its noise, a frozen ADC repeats one.
    """

    sample_rate_hz: float = param(200.0, 'both channels are read at this rate on the node '
                                  'clock', lo=1.0, hi=10000.0, read_only=True)
    min_pa: float = param(-1.0e4, 'below this: below_range (the transducer reads from 0; a '
                          'little below for the noise of an empty circuit)', lo=-1e9, hi=1e9)
    max_pa: float = param(1.0e6, 'above this: above_range (the transducer\'s full scale)',
                          lo=-1e9, hi=1e9)
    full_scale_v: float = param(10.5, 'ADC input range +/-: a reading beyond is out of range',
                                lo=0.0, lo_open=True, hi=1000.0)
    stuck_time_s: float = param(2.0, 'no change above stuck_tolerance_pa for this long: stuck',
                                lo=1e-3, hi=3600.0)
    stuck_tolerance_pa: float = param(10.0, 'a change at most this big counts as no change',
                                      lo=0.0, hi=1e9)
    spike_threshold_pa: float = param(5.0e4, 'a jump between consecutive readings bigger than '
                                      'the circuit can move in one sample period: spike',
                                      lo=0.0, lo_open=True, hi=1e10)
    dropout_timeout_s: float = param(0.2, 'no reading for this long: dropout', lo=1e-3,
                                     hi=60.0)
    recovery_samples: int = param(5, 'sane readings withheld after a fault (and at start) '
                                  'before publishing again', lo=1, hi=100000)
    noise_std_pa: float = param(1000.0, 'the transducer\'s noise (1 sigma): the published '
                                'variance is its square', lo=0.0, hi=1e9)
    iio: PressureIioParams = nested(PressureIioParams, read_only=True)
    p1: PressureChannelParams = nested(PressureChannelParams)
    p2: PressureChannel2Params = nested(PressureChannel2Params)

    def check(self) -> None:
        if not self.min_pa < self.max_pa:
            raise ConfigError(f'min_pa={self.min_pa} must be below max_pa={self.max_pa}')
        period_s = 1.0 / self.sample_rate_hz
        if self.dropout_timeout_s < 2.0 * period_s:
            raise ConfigError(f'dropout_timeout_s={self.dropout_timeout_s} is shorter than two '
                              f'sample periods at sample_rate_hz={self.sample_rate_hz}')
        if self.stuck_time_s < 3.0 * period_s:
            raise ConfigError(f'stuck_time_s={self.stuck_time_s} is shorter than three '
                              f'sample periods at sample_rate_hz={self.sample_rate_hz}')
        if self.stuck_tolerance_pa >= self.spike_threshold_pa:
            raise ConfigError(f'stuck_tolerance_pa={self.stuck_tolerance_pa} must be below '
                              f'spike_threshold_pa={self.spike_threshold_pa}')
        if self.p1.channel == self.p2.channel:
            raise ConfigError(f'p1.channel and p2.channel are both {self.p1.channel}: one '
                              'transducer per channel')
        for name in CIRCUITS:
            check_range_readable(self.channel(name).scale(), self.min_pa, self.max_pa,
                                 self.full_scale_v, f'{name} min_pa..max_pa')

    def channel(self, name: str) -> PressureChannelParams:
        """The channel ``p1`` or ``p2``."""
        if name not in CIRCUITS:
            raise ConfigError(f'pressure channel {name!r}: p1 or p2')
        return self.p1 if name == 'p1' else self.p2

    def limits(self) -> CheckLimits:
        return CheckLimits(lo=self.min_pa, hi=self.max_pa, full_scale_v=self.full_scale_v,
                           spike_threshold=self.spike_threshold_pa,
                           stuck_tolerance=self.stuck_tolerance_pa,
                           stuck_time_s=self.stuck_time_s,
                           dropout_timeout_s=self.dropout_timeout_s,
                           recovery_samples=self.recovery_samples)

    @property
    def variance_pa2(self) -> float:
        return self.noise_std_pa ** 2


def pressure_checker(params: PressureSensorsParams, name: str,
                     start_ns: int) -> SampleChecker:
    """The checker of transducer ``name`` (``p1``/``p2``)."""
    return SampleChecker(params.limits(), params.channel(name).scale().to_value, start_ns)


def reconfigure(checker: SampleChecker, params: PressureSensorsParams, name: str) -> None:
    """New parameters for a running checker (its history restarts)."""
    checker.set_limits(params.limits(), params.channel(name).scale().to_value)


def fault_text(fault: str, p: PressureSensorsParams, problem: str = '') -> str:
    """The fault in words, for ``/diagnostics``."""
    return {
        'time_backwards': 'sample time went backwards',
        'unreadable': f'the ADC gave no number ({problem or "unreadable"})',
        'nan': 'reading is NaN',
        'inf': 'reading is infinite',
        'below_range': f'reading below {p.min_pa:g} Pa (or below -{p.full_scale_v} V)',
        'above_range': f'reading above {p.max_pa:g} Pa (or above {p.full_scale_v} V)',
        'spike': f'jump above {p.spike_threshold_pa:g} Pa between readings',
        'stuck': f'no change above {p.stuck_tolerance_pa:g} Pa for {p.stuck_time_s} s',
        'dropout': f'no reading for {p.dropout_timeout_s} s',
    }[fault]
