"""The LVDT driver's core: parameters, calibration, sanity checks and the backend readers.

One driver per sensor (``side`` left or right). A reading is a voltage and the time it was
sampled (integer nanoseconds, passed in: nothing here reads a clock). :class:`Calibration`
turns volts into the vertical displacement ``z`` (m, positive up), :class:`LvdtChecker` decides
whether the reading may be published or is a fault, and :class:`IioReader`,
:class:`SerialLineParser` and :class:`SerialPortReader` get voltages from a Linux IIO ADC or a
serial DAQ. The node ``his_control.ros.lvdt_driver`` only converts messages around these.

Fault classes (:data:`FAULTS`), checked in this order on every reading:

``time_backwards``
    the sample time is earlier than the previous one (a clock jump, a reordered message).
``nan``, ``inf``
    the voltage is not a finite number.
``out_of_stroke``
    ``|v| > calibration.full_scale_v`` (the ADC cannot read that) or ``|z| > stroke_m``.
``spike``
    ``z`` jumps by more than ``spike_threshold_m`` from the previous reading *and* from the last
    sane one. Comparing with both drops an isolated outlier (the reading after it is close to
    the last sane one again) and accepts a genuine level change (the readings after it are
    close to each other), which must then pass the recovery like any fault.
``stuck``
    no change bigger than ``stuck_tolerance_m`` for ``stuck_time_s``: a live LVDT always shows
    its electrical noise, a frozen ADC, cable or bridge repeats one value.
``dropout``
    no reading at all for ``dropout_timeout_s`` (found by :meth:`LvdtChecker.poll`).

A fault stops publishing. After it (and at start) the next ``recovery_samples`` sane readings
are withheld and publishing resumes with the one after, so a burst of up to
``recovery_samples`` consecutive outliers never reaches the output.
"""
from __future__ import annotations

import math
import re
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from his_control.core.errors import ConfigError, SampleError
from his_control.core.params import Params, nested, param

NS = 1_000_000_000

SIDES = ('auto', 'left', 'right')
BACKENDS = ('topic', 'iio', 'serial')
CALIBRATION_MODELS = ('linear', 'polynomial')
LINE_FORMATS = ('volts', 'time_volts')
#: Every fault class the checker reports, in the order of the checks.
FAULTS = ('time_backwards', 'nan', 'inf', 'out_of_stroke', 'spike', 'stuck', 'dropout')
#: Faults that are dropped readings of a sensor that otherwise works: a warning, not an error.
TRANSIENT_FAULTS = ('spike', 'time_backwards')

#: Highest polynomial degree accepted: a calibration needs a few terms, more is over-fitting.
MAX_POLYNOMIAL_DEGREE = 7
#: Points on which a polynomial's slope is checked for monotonicity (besides its zeros).
_SLOPE_GRID = 2001


# --- parameters ----------------------------------------------------------------------------
@dataclass(frozen=True)
class CalibrationParams(Params):
    """Volts -> metres: linear ``z = gain (v - offset)`` or a polynomial in ``v``.

    A polynomial is ``z = c[0] v^n + ... + c[n-1] v + c[n]`` (m, v in volts, coefficients
    highest power first, ``numpy.polyval`` order). It must be strictly monotonic on
    ``+/- full_scale_v``, so that every displacement has exactly one voltage.
    """

    model: str = param('linear', 'linear: gain_m_per_v and offset_v; polynomial: '
                       'polynomial_v_to_m', choices=CALIBRATION_MODELS)
    gain_m_per_v: float = param(0.01, 'linear: displacement per volt (1 / sensitivity; '
                                'negative for a sensor mounted upside down)', lo=-1e3, hi=1e3)
    offset_v: float = param(0.0, 'linear: sensor output at zero displacement',
                            lo=-100.0, hi=100.0)
    polynomial_v_to_m: list[float] = param(
        [0.01, 0.0], 'polynomial: coefficients volts -> metres, highest power first '
        '(used when model is polynomial)')
    full_scale_v: float = param(10.5, 'ADC input range +/-: readings beyond are out of stroke; '
                                'a polynomial must be monotonic inside it',
                                lo=0.0, lo_open=True, hi=1000.0)

    def check(self) -> None:
        if self.model == 'linear' and self.gain_m_per_v == 0.0:
            raise ConfigError('gain_m_per_v=0.0: a linear calibration needs a non-zero gain')
        if self.model == 'polynomial':
            _check_polynomial(self.polynomial_v_to_m, self.full_scale_v)


def _check_polynomial(coeffs: Sequence[float], full_scale_v: float) -> None:
    """Refuse a polynomial that is not strictly monotonic on ``+/- full_scale_v``."""
    if not 2 <= len(coeffs) <= MAX_POLYNOMIAL_DEGREE + 1:
        raise ConfigError(f'polynomial_v_to_m={list(coeffs)}: needs 2 to '
                          f'{MAX_POLYNOMIAL_DEGREE + 1} coefficients (degree 1 to '
                          f'{MAX_POLYNOMIAL_DEGREE}), highest power first')
    slope = np.polyder(np.asarray(coeffs, dtype=float))
    if not np.any(slope):
        raise ConfigError(f'polynomial_v_to_m={list(coeffs)}: constant, it cannot calibrate')
    if slope.size > 1:
        for root in np.roots(slope):
            if abs(root.imag) <= 1e-9 * max(1.0, abs(root.real)) and \
                    abs(root.real) <= full_scale_v:
                raise ConfigError(
                    f'polynomial_v_to_m={list(coeffs)}: not monotonic, its slope is zero at '
                    f'{root.real:.6g} V inside +/-full_scale_v={full_scale_v} V')
    # The roots catch every sign change; the grid guards against ill-conditioned roots.
    grid = np.polyval(slope, np.linspace(-full_scale_v, full_scale_v, _SLOPE_GRID))
    if not (np.all(grid > 0.0) or np.all(grid < 0.0)):
        raise ConfigError(f'polynomial_v_to_m={list(coeffs)}: not monotonic on '
                          f'+/-full_scale_v={full_scale_v} V')


@dataclass(frozen=True)
class IioParams(Params):
    """Linux IIO ADC backend: one channel of one device, polled at ``sample_rate_hz``."""

    device_dir: str = param('/sys/bus/iio/devices/iio:device0', 'sysfs folder of the ADC')
    channel: int = param(0, 'K in in_voltage<K>_raw', lo=0, hi=255)


@dataclass(frozen=True)
class SerialParams(Params):
    """Serial DAQ backend: text lines, see :class:`SerialLineParser` for the formats."""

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
    calibration: CalibrationParams = nested(CalibrationParams)
    iio: IioParams = nested(IioParams, read_only=True)
    serial: SerialParams = nested(SerialParams, read_only=True)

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


# --- calibration ---------------------------------------------------------------------------
class Calibration:
    """Volts <-> metres for one sensor (see :class:`CalibrationParams`)."""

    def __init__(self, params: CalibrationParams) -> None:
        self.params = params
        self._poly: NDArray[np.float64] | None = None
        if params.model == 'polynomial':
            self._poly = np.asarray(params.polynomial_v_to_m, dtype=float)

    def to_m(self, volts: float) -> float:
        """Displacement (m) for a sensor voltage (V)."""
        p = self.params
        if self._poly is None:
            return p.gain_m_per_v * (volts - p.offset_v)
        return float(np.polyval(self._poly, volts))

    def to_v(self, z_m: float) -> float:
        """Sensor voltage (V) for a displacement (m); SampleError outside the ADC range.

        The polynomial is inverted by its real root inside ``+/- full_scale_v`` (there is at
        most one: it is monotonic there), polished with a Newton step.
        """
        p = self.params
        fs = p.full_scale_v
        if self._poly is None:
            v = z_m / p.gain_m_per_v + p.offset_v
        else:
            shifted = self._poly.copy()
            shifted[-1] -= z_m
            tol = 1e-9 * fs
            real = [r.real for r in np.roots(shifted)
                    if abs(r.imag) <= 1e-7 * max(1.0, abs(r.real)) and abs(r.real) <= fs + tol]
            if not real:
                raise SampleError(f'{z_m} m: no voltage within +/-{fs} V reads this')
            v = min(real, key=lambda r: abs(np.polyval(shifted, r)))
            slope = float(np.polyval(np.polyder(self._poly), v))
            v -= float(np.polyval(shifted, v)) / slope
        if not abs(v) <= fs * (1.0 + 1e-9):
            raise SampleError(f'{z_m} m: needs {v:.6g} V, beyond +/-{fs} V')
        return float(v)


# --- sanity checks -------------------------------------------------------------------------
@dataclass(frozen=True)
class LvdtVerdict:
    """What became of one reading.

    ``status`` is ``'ok'`` (publish ``z_m``), ``'withheld'`` (sane, but the sensor is still
    recovering or starting) or the fault class of the reading (:data:`FAULTS`).
    ``z_m`` (m) is set only when ``status`` is ``'ok'``: it is always finite and in stroke.
    """

    status: str
    z_m: float | None = None

    @property
    def ok(self) -> bool:
        """True when the reading is to be published."""
        return self.status == 'ok'


class LvdtChecker:
    """Classifies readings of one LVDT and decides what may be published.

    ``state`` is ``'startup'`` until the first readings have passed the recovery,
    ``'ok'`` while publishing, else the fault class that stopped publishing; ``active`` says
    whether that fault is still present (False while recovering). ``counts`` has one counter
    per fault class: readings rejected, and for ``dropout`` the episodes (a dropout needs a
    reading before it; ``silent`` says that none has come for ``dropout_timeout_s``).
    """

    def __init__(self, params: LvdtDriverParams, start_ns: int) -> None:
        """Start with no reading; ``start_ns`` is where the first dropout wait begins."""
        self.counts: dict[str, int] = {f: 0 for f in FAULTS}
        self.received = 0
        self.published = 0
        self.last_volts: float | None = None
        self.last_z_m: float | None = None
        self._last_rx_ns = int(start_ns)
        self._last_stamp_ns: int | None = None
        self._in_dropout = False
        self.silent = False
        self.reconfigure(params)

    def reconfigure(self, params: LvdtDriverParams) -> None:
        """Take new parameters; the reading history restarts (its metres may have changed)."""
        self.params = params
        self.calibration = Calibration(params.calibration)
        self._stuck_ns = int(round(params.stuck_time_s * NS))
        self._dropout_ns = int(round(params.dropout_timeout_s * NS))
        self._forget()
        self.state = 'startup'
        self.active = False
        self.recovery_left = params.recovery_samples

    def _forget(self) -> None:
        self._prev_z: float | None = None     # the previous reading in stroke, whatever it was
        self._good_z: float | None = None     # the last sane reading
        self._anchor_z: float | None = None   # start of the current run without change
        self._anchor_ns = 0

    @property
    def fault(self) -> str | None:
        """The fault class that stopped publishing (None while publishing or starting)."""
        return self.state if self.state in FAULTS else None

    def update(self, volts: float, stamp_ns: int, received_ns: int | None = None) -> LvdtVerdict:
        """Check one reading: ``volts`` (V) sampled at ``stamp_ns``.

        ``received_ns`` is when it arrived on the clock :meth:`poll` is called with (the
        sample time if not given): sample stamps may come from another clock (a DAQ, the sim).
        """
        stamp_ns = int(stamp_ns)
        self.received += 1
        self._last_rx_ns = stamp_ns if received_ns is None else int(received_ns)
        self._in_dropout = False
        self.silent = False
        self.last_volts = volts
        if self._last_stamp_ns is not None and stamp_ns < self._last_stamp_ns:
            # Adopt the new time line: the readings after a clock jump are compared with it.
            self._last_stamp_ns = stamp_ns
            self._anchor_z = None
            return self._reject('time_backwards')
        self._last_stamp_ns = stamp_ns
        if math.isnan(volts):
            return self._reject('nan')
        if math.isinf(volts):
            return self._reject('inf')
        p = self.params
        if abs(volts) > p.calibration.full_scale_v:
            return self._reject('out_of_stroke')
        z = self.calibration.to_m(volts)
        if not abs(z) <= p.stroke_m:
            return self._reject('out_of_stroke')
        thr = p.spike_threshold_m
        refs = [r for r in (self._prev_z, self._good_z) if r is not None]
        self._prev_z = z
        if refs and all(abs(z - r) > thr for r in refs):
            return self._reject('spike')
        if self._anchor_z is None or abs(z - self._anchor_z) > p.stuck_tolerance_m:
            self._anchor_z, self._anchor_ns = z, stamp_ns
        elif stamp_ns - self._anchor_ns >= self._stuck_ns:
            return self._reject('stuck')
        self._good_z = z
        self.last_z_m = z
        self.active = False
        if self.state != 'ok':
            if self.recovery_left > 0:
                self.recovery_left -= 1
                return LvdtVerdict('withheld')
            self.state = 'ok'
        self.published += 1
        return LvdtVerdict('ok', z)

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
            # The frame moved unseen: the history says nothing about the next reading.
            self._forget()
        return 'dropout'

    def _reject(self, fault: str) -> LvdtVerdict:
        self.counts[fault] += 1
        self._enter(fault)
        return LvdtVerdict(fault)

    def _enter(self, fault: str) -> None:
        self.state = fault
        self.active = True
        self.recovery_left = self.params.recovery_samples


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


# --- backends ------------------------------------------------------------------------------
class IioReader:
    """One voltage channel of a Linux IIO ADC, read through sysfs.

    Per the IIO sysfs ABI (Documentation/ABI/testing/sysfs-bus-iio): ``in_voltage<K>_raw``
    with ``in_voltage<K>_scale`` (or the device-wide ``in_voltage_scale``) and the optional
    ``in_voltage<K>_offset`` (or ``in_voltage_offset``) give millivolts as
    ``(raw + offset) * scale``; a driver without raw may offer ``in_voltage<K>_input``
    (already millivolts). Scale and offset are read once here: restart after changing the
    ADC's range. Differential channels (``in_voltage0-voltage1_raw``) are not handled.
    """

    def __init__(self, device_dir: str | Path, channel: int) -> None:
        """Find the channel's files; ConfigError naming what is missing."""
        self.device_dir = Path(device_dir)
        self.channel = int(channel)
        self.read_errors = 0
        d = self.device_dir
        if not d.is_dir():
            raise ConfigError(f'iio.device_dir={str(d)!r}: no such folder')
        k = self.channel
        raw = d / f'in_voltage{k}_raw'
        processed = d / f'in_voltage{k}_input'
        if raw.exists():
            self._path = raw
            scale = _first_existing(d, f'in_voltage{k}_scale', 'in_voltage_scale')
            if scale is None:
                raise ConfigError(f'iio: {d} has no in_voltage{k}_scale nor in_voltage_scale')
            self.scale_mv = _read_number(scale)
            offset = _first_existing(d, f'in_voltage{k}_offset', 'in_voltage_offset')
            self.offset = _read_number(offset) if offset is not None else 0.0
        elif processed.exists():
            self._path = processed
            self.scale_mv, self.offset = 1.0, 0.0
        else:
            found = sorted(p.name for p in d.glob('in_voltage*_raw'))
            raise ConfigError(f'iio: {d} has no in_voltage{k}_raw nor in_voltage{k}_input '
                              f'(channels there: {", ".join(found) or "none"})')
        if not math.isfinite(self.scale_mv) or self.scale_mv == 0.0:
            raise ConfigError(f'iio: {d} channel {k}: unusable scale {self.scale_mv}')

    @property
    def source(self) -> str:
        """The file read per sample, for diagnostics."""
        return str(self._path)

    def read_volts(self) -> float:
        """One reading (V); SampleError (and a counted read error) if the file is unreadable."""
        try:
            text = self._path.read_text()
            value = float(_parse_number(text.strip()))
        except (OSError, ValueError) as exc:
            self.read_errors += 1
            raise SampleError(f'iio: cannot read {self._path}: {exc}') from None
        return (value + self.offset) * self.scale_mv / 1000.0


def _first_existing(d: Path, *names: str) -> Path | None:
    return next((d / n for n in names if (d / n).exists()), None)


def _read_number(path: Path) -> float:
    try:
        return _parse_number(path.read_text().strip())
    except (OSError, ValueError) as exc:
        raise ConfigError(f'iio: cannot read a number from {path}: {exc}') from None


_NUMBER = re.compile(r'[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)',
                     re.IGNORECASE)


def _parse_number(text: str) -> float:
    """A decimal number (``nan`` and ``inf`` allowed); ValueError for anything else."""
    if not _NUMBER.fullmatch(text):
        raise ValueError(f'not a number: {text[:40]!r}')
    return float(text)


@dataclass(frozen=True)
class SerialLine:
    """One parsed DAQ line: the voltage (V) and, in time_volts format, the DAQ's time (s)."""

    volts: float
    device_time_s: float | None = None


class SerialLineParser:
    """Splits a serial byte stream into readings; bad lines are counted, never raised.

    Formats (ASCII, one reading per line, ``\\n`` or ``\\r\\n`` terminated):

    ``volts``
        ``<volts>``, e.g. ``-3.2105``
    ``time_volts``
        ``<device time in s>,<volts>``, e.g. ``12.345,-3.2105`` (spaces around the comma
        allowed); the device time is passed on, not used as the stamp.

    Numbers are decimal (exponent allowed); ``nan`` and ``inf`` are passed on for the checker
    to classify. Blank lines are skipped. Anything else, and a line longer than
    ``max_line_bytes``, is garbage: counted in ``garbage`` and dropped. Until ``synced``, bytes
    up to the first line end are dropped: a port opened mid-line starts with a fragment.
    """

    def __init__(self, line_format: str = 'volts', *, synced: bool = False,
                 max_line_bytes: int = 128) -> None:
        """Parse ``line_format`` lines; ``synced`` if the stream starts at a line boundary."""
        if line_format not in LINE_FORMATS:
            raise ConfigError(f'line_format={line_format!r}: must be one of '
                              f'{", ".join(LINE_FORMATS)}')
        self.line_format = line_format
        self.max_line_bytes = max_line_bytes
        self.synced = synced
        self.lines = 0
        self.garbage = 0
        self._buf = bytearray()
        self._overlong = False

    def resync(self) -> None:
        """Forget the partial line; drop bytes up to the next line end (a reopened port)."""
        self._buf.clear()
        self._overlong = False
        self.synced = False

    def feed(self, data: bytes) -> list[SerialLine]:
        """Take bytes as they came; the complete lines' readings, in order."""
        out: list[SerialLine] = []
        self._buf.extend(data)
        while True:
            end = self._buf.find(b'\n')
            if end < 0:
                break
            line = bytes(self._buf[:end])
            del self._buf[:end + 1]
            if not self.synced:
                self.synced = True
                continue
            if self._overlong:
                self._overlong = False  # its end: already counted
                continue
            parsed = self._parse(line)
            if parsed is not None:
                out.append(parsed)
        if len(self._buf) > self.max_line_bytes:
            # No line end in sight: a wrong baud rate or a binary stream. Drop to the next one.
            self._buf.clear()
            if self.synced and not self._overlong:
                self.garbage += 1
            self._overlong = True
        return out

    def _parse(self, line: bytes) -> SerialLine | None:
        text = line.strip(b' \t\r')
        if not text:
            return None
        if len(text) > self.max_line_bytes:
            self.garbage += 1
            return None
        try:
            fields = [f.strip() for f in text.decode('ascii').split(',')]
            if self.line_format == 'volts':
                if len(fields) != 1:
                    raise ValueError('one field expected')
                reading = SerialLine(_parse_number(fields[0]))
            else:
                if len(fields) != 2:
                    raise ValueError('two fields expected')
                t = _parse_number(fields[0])
                if not math.isfinite(t):
                    raise ValueError('non-finite device time')
                reading = SerialLine(_parse_number(fields[1]), t)
        except (UnicodeDecodeError, ValueError):
            self.garbage += 1
            return None
        self.lines += 1
        return reading


def spread_stamps(rx_ns: int, count: int, period_ns: int, after_ns: int | None) -> list[int]:
    """Stamps for ``count`` readings that arrived together at ``rx_ns``.

    A serial read returns what queued since the last one; the readings were sampled about a
    period apart, the last at about ``rx_ns``. Stamps go back from ``rx_ns`` one period each,
    strictly increasing and later than ``after_ns`` (the previous batch's last stamp).
    A clock that went back (``rx_ns <= after_ns``) gets ``rx_ns`` for all: the checker sees it.
    """
    if count <= 0:
        return []
    if after_ns is not None and rx_ns <= after_ns:
        return [rx_ns] * count
    out: list[int] = []
    last = after_ns if after_ns is not None else rx_ns - count * period_ns - 1
    for i in range(count):
        t = max(rx_ns - (count - 1 - i) * period_ns, last + 1)
        out.append(t)
        last = t
    return out


class SerialPortReader:
    """Reads DAQ lines from a serial port without blocking; reopens a lost port.

    A thin layer over pyserial (``timeout=0``): :meth:`read` returns the readings that
    arrived since the last call, stamped with :func:`spread_stamps` from the receipt time.
    """

    def __init__(self, port: str, baud_rate: int, line_format: str, sample_period_ns: int,
                 retry_s: float = 1.0) -> None:
        """Open ``port``; ConfigError if it cannot be opened (a wrong path at start)."""
        self.port = port
        self.baud_rate = baud_rate
        self.parser = SerialLineParser(line_format)
        self.sample_period_ns = int(sample_period_ns)
        self.retry_ns = int(retry_s * NS)
        self.port_errors = 0
        self.last_error = ''
        self._serial: Any = None
        self._last_stamp: int | None = None
        self._last_attempt_ns: int | None = None
        try:
            self._open()
        except OSError as exc:
            raise ConfigError(f'serial.port={port!r}: cannot open: {exc}') from None

    @property
    def is_open(self) -> bool:
        """True while the port is open."""
        return self._serial is not None

    def _open(self) -> None:
        import serial  # pyserial: imported here so the rest of the module needs none
        self._serial = serial.Serial(self.port, self.baud_rate, timeout=0)
        self._serial.reset_input_buffer()
        self.parser.resync()

    def read(self, now_ns: int) -> list[tuple[int, SerialLine]]:
        """Readings received by ``now_ns`` with their stamps; [] when none or the port is lost."""
        if self._serial is None:
            if self._last_attempt_ns is not None and now_ns - self._last_attempt_ns < \
                    self.retry_ns:
                return []
            self._last_attempt_ns = now_ns
            try:
                self._open()
            except OSError as exc:  # serial.SerialException is an OSError
                self.last_error = f'cannot reopen {self.port}: {exc}'
                return []
        try:
            data = self._serial.read(4096)
        except OSError as exc:
            self.port_errors += 1
            self.last_error = f'{self.port} lost: {exc}'
            self._last_attempt_ns = now_ns
            self.close()
            return []
        lines = self.parser.feed(data) if data else []
        stamps = spread_stamps(now_ns, len(lines), self.sample_period_ns, self._last_stamp)
        if stamps:
            self._last_stamp = stamps[-1]
        return list(zip(stamps, lines))

    def close(self) -> None:
        """Close the port (safe to call twice)."""
        if self._serial is not None:
            try:
                self._serial.close()
            except OSError:
                pass
            self._serial = None
