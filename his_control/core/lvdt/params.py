"""What one LVDT driver (node ``lvdt_driver``, run per side) is configured by.

The backend sections (``iio``, ``serial``) configure the readers of :mod:`his_control.io`;
:func:`resolve_side` tells the sensor from the parameter and the node name.
"""
from __future__ import annotations

from dataclasses import dataclass

from his_control.core.errors import ConfigError, SampleError
from his_control.core.lvdt.calibration import Calibration, CalibrationParams
from his_control.core.params import Params, nested, param
from his_control.core.rate import RateCheckParams

SIDES = ('auto', 'left', 'right')
BACKENDS = ('topic', 'iio', 'serial')
LINE_FORMATS = ('volts', 'time_volts')


@dataclass(frozen=True)
class IioParams(Params):
    """Linux IIO ADC backend: one channel of one device, polled at ``sample_rate_hz``."""

    device_dir: str = param('/sys/bus/iio/devices/iio:device0', 'sysfs folder of the ADC')
    channel: int = param(0, 'K in in_voltage<K>_raw', lo=0, hi=255)


@dataclass(frozen=True)
class SerialParams(Params):
    """Serial DAQ backend: text lines, see :class:`his_control.io.serial_daq.SerialLineParser`."""

    port: str = param('/dev/ttyUSB0', 'serial device of the DAQ')
    baud_rate: int = param(115200, 'serial line speed (a USB CDC device ignores it)',
                           lo=50, hi=4_000_000)
    line_format: str = param('volts', "volts: '<volts>' per line; time_volts: "
                             "'<device time s>,<volts>' per line", choices=LINE_FORMATS)


@dataclass(frozen=True)
class LvdtDriverParams(Params):
    """Everything one LVDT driver is configured by (node ``lvdt_driver``, run per side).

    The defaults match the simulated rig (config/sim_rig.yaml: 100 V/m, offset 0 V, stroke
    0.1 m, 200 Hz, noise 0.01 V = 0.1 mm rms).

    Choosing ``spike_threshold_m``: the fastest the frame can move at the sensor is
    ``lever_arm_m * max_roll_rate_rad_s``, so two readings ``1 / f`` apart differ by at most
    ``a * w_max / f`` plus noise (the difference of two readings has ``sqrt(2)`` times the
    sensor's noise). Take ``threshold > a * w_max / f + 6 sqrt(2) sigma_z`` with a margin.
    The rig: a = 0.5 m; the passive drop tests reach 0.53 rad/s (step) and 0.97 rad/s
    (release from 4.56 deg) in the simulator, so take w_max = 1 rad/s; f = 200 Hz;
    sigma_z = 0.1 mm: 0.5 * 1 / 200 + 0.85e-3 = 3.4 mm, so 10 mm (the default) leaves a
    margin of 3 and still catches the simulated 2 V (20 mm) spikes. Lower the sample rate and
    the threshold must grow in proportion.

    Choosing ``stuck_tolerance_m`` and ``stuck_time_s``: the tolerance below the noise
    (sigma_z) and above the ADC's resolution, the time long enough that noise cannot stay
    inside the tolerance by chance: with ``p = 2 tol / (sigma_z sqrt(2 pi))`` (0.08 at the
    defaults) that chance is ``p`` to the power of the samples in ``stuck_time_s`` (100).
    A noise-free source (the simulator with noise_std_v 0) at rest does look stuck.
    """

    side: str = param('auto', 'which LVDT: left, right, or auto (from the node name '
                      'lvdt_left / lvdt_right)', choices=SIDES, read_only=True)
    backend: str = param('topic', 'where readings come from: topic (lvdt/<side>/raw), iio '
                         '(Linux IIO ADC) or serial (text lines from a DAQ)', choices=BACKENDS,
                         read_only=True)
    sample_rate_hz: float = param(200.0, 'nominal sample rate: iio is polled at it, the serial '
                                  'port read at twice it', lo=1.0, hi=10000.0, read_only=True)
    stroke_m: float = param(0.1, 'measuring range either side of zero: beyond is out of stroke',
                            lo=0.0, lo_open=True, hi=2.0)
    stuck_time_s: float = param(0.5, 'no change above stuck_tolerance_m for this long: stuck',
                                lo=1e-3, hi=3600.0)
    stuck_tolerance_m: float = param(1e-5, 'a change at most this big counts as no change '
                                     '(below the noise, above the ADC resolution)',
                                     lo=0.0, hi=0.1)
    dropout_timeout_s: float = param(0.2, 'no reading for this long: dropout',
                                     lo=1e-3, hi=60.0)
    spike_threshold_m: float = param(0.01, 'a jump between consecutive readings bigger than '
                                     'the frame can move in one sample period: spike',
                                     lo=0.0, lo_open=True, hi=4.0)
    recovery_samples: int = param(5, 'sane readings withheld after a fault (and at start) '
                                  'before publishing again', lo=1, hi=100000)
    future_stamp_tolerance_s: float = param(0.02, 'topic backend: a raw sample stamped more '
                                            'than this ahead of the node clock is refused '
                                            '(counted), never published', lo=0.0, hi=1.0,
                                            read_only=True)
    zero_samples: int = param(100, 'the zero service averages the last this many sane '
                              'readings (all since the last fault or parameter change)',
                              lo=1, hi=100000)
    zero_max_spread_m: float = param(1e-3, 'the zero service refuses when those readings '
                                     'spread (max - min) more than this: not at rest',
                                     lo=0.0, lo_open=True, hi=0.1)
    calibration: CalibrationParams = nested(CalibrationParams)
    iio: IioParams = nested(IioParams, read_only=True)
    serial: SerialParams = nested(SerialParams, read_only=True)
    #: the band of the published sample rate (sample_rate_hz): its own status
    #: '<node>: sample rate'
    rate_check: RateCheckParams = nested(RateCheckParams)

    def check(self) -> None:
        period_s = 1.0 / self.sample_rate_hz
        if self.dropout_timeout_s < 2.0 * period_s:
            raise ConfigError(f'dropout_timeout_s={self.dropout_timeout_s} is shorter than two '
                              f'sample periods at sample_rate_hz={self.sample_rate_hz}')
        if self.stuck_time_s < 3.0 * period_s:
            raise ConfigError(f'stuck_time_s={self.stuck_time_s} is shorter than three '
                              f'sample periods at sample_rate_hz={self.sample_rate_hz}')
        if self.stuck_tolerance_m >= self.spike_threshold_m:
            raise ConfigError(f'stuck_tolerance_m={self.stuck_tolerance_m} must be below '
                              f'spike_threshold_m={self.spike_threshold_m}')
        cal = Calibration(self.calibration)
        for z in (-self.stroke_m, self.stroke_m):
            try:
                cal.to_v(z)
            except SampleError:
                raise ConfigError(
                    f'stroke_m={self.stroke_m}: {z:+g} m needs a voltage beyond '
                    f'+/-full_scale_v={self.calibration.full_scale_v} V with this '
                    'calibration') from None


def resolve_side(side: str, node_name: str) -> str:
    """The sensor side from the ``side`` parameter and the node name; ConfigError if unclear.

    ``auto`` takes it from a node name ending in ``left`` or ``right`` (``lvdt_left``); an
    explicit side that contradicts such a name is refused (two drivers on one topic).
    """
    named = next((s for s in ('left', 'right') if node_name.endswith('_' + s)
                  or node_name == s), None)
    if side == 'auto':
        if named is None:
            raise ConfigError(f'side: the node name {node_name!r} does not say the side; set '
                              'side:=left or side:=right (or name the node lvdt_left / '
                              'lvdt_right)')
        return named
    if side not in ('left', 'right'):
        raise ConfigError(f'side={side!r}: must be left, right or auto')
    if named is not None and named != side:
        raise ConfigError(f'side={side!r} contradicts the node name {node_name!r}')
    return side
