"""A simulated sysfs for the rig's I/O: an IIO device folder, a counter, GPIO-like lines.

The simulator writes the inputs (LVDTs, pressures, load cell: ``in_voltage<K>_raw`` quantised
like the ADC) and reads what the drivers wrote to the outputs (``out_voltage<K>_raw``: the
velocity command, the roll actuator's command), so the real readers and writers of
:mod:`his_control.io` run unchanged against it. Layout under ``root``::

    iio:device0/name, in_voltage<K>_{raw,scale,offset}, out_voltage<K>_{raw,scale,offset}
                [, out_voltage<K>_powerdown, in_count<K>_raw]
    counter0/count<K>/count [, ceiling]          (the Linux counter subsystem)
    gpio/<name>/value, direction                 (sysfs-GPIO-like lines)

Every file the simulator writes is replaced atomically (a temp file in the same folder, then
``os.replace``), so a reader never sees a partial value. Reading an output never raises: a
missing or unparsable file gives None with the reason. Faults (:data:`FAULTS`) are injected
per file and healed; writes the simulator makes meanwhile are kept and applied on healing.
"""
from __future__ import annotations

import math
import os
import shutil
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path

from his_control.core.errors import ConfigError, SampleError

#: Injectable faults: the file removed, holding garbage, chmod'ed unreadable or unwritable
#: (no effect on root: see :func:`chmod_blocks_access`), replaced by a directory (read and
#: write fail even for root).
FAULTS = ('missing', 'garbage', 'unreadable', 'unwritable', 'directory')

#: The rig's channels in :func:`rig_device`.
LVDT_LEFT, LVDT_RIGHT, PRESSURE_1, PRESSURE_2, LOAD_CELL = 0, 1, 2, 3, 4
SPEED_COMMAND, ROLL_ACTUATOR = 0, 1
MOTOR_COUNTER = 0
DRIVE_ENABLE, DRIVE_FAULT = 'drive_enable', 'drive_fault'


@dataclass(frozen=True)
class Converter:
    """A converter channel's codes: ``bits`` wide, two's complement when ``signed``;
    volts = (raw + offset) * scale_mv / 1000 (the IIO ABI)."""

    bits: int = 16
    signed: bool = True
    scale_mv: float = 0.3125          # +-10.24 V over a signed 16-bit code
    offset: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.bits <= 32:
            raise ConfigError(f'bits={self.bits}: a converter has 1 to 32 bits')
        if not math.isfinite(self.scale_mv) or self.scale_mv <= 0.0:
            raise ConfigError(f'scale_mv={self.scale_mv}: must be finite and positive')

    @property
    def raw_min(self) -> int:
        return -(1 << (self.bits - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        return (1 << (self.bits - 1)) - 1 if self.signed else (1 << self.bits) - 1

    def code(self, volts: float) -> int:
        """The code nearest ``volts``, saturated at the ends of the range (as an ADC does)."""
        if math.isnan(volts):
            raise SampleError('converter: NaN volts has no code')
        if math.isinf(volts):
            return self.raw_max if volts > 0 else self.raw_min
        raw = round(volts * 1000.0 / self.scale_mv - self.offset)
        return min(max(raw, self.raw_min), self.raw_max)

    def volts(self, raw: int) -> float:
        return (raw + self.offset) * self.scale_mv / 1000.0


#: A bipolar +-10 V DAC with unsigned codes: code 32768 is 0 V.
BIPOLAR_DAC = Converter(bits=16, signed=False, scale_mv=20000.0 / 65536.0, offset=-32768)


@dataclass(frozen=True)
class OutputReading:
    """What a driver wrote to an output: volts and code, or None with the reason."""

    volts: float | None
    raw: int | None
    problem: str = ''


def chmod_blocks_access(folder: str | Path) -> bool:
    """Whether chmod stops this process reading a file (False as root or with
    CAP_DAC_OVERRIDE): tests of the 'unreadable'/'unwritable' faults need it."""
    probe = Path(tempfile.mkstemp(dir=folder, prefix='.chmod_probe')[1])
    try:
        probe.chmod(0)
        try:
            probe.read_bytes()
        except PermissionError:
            return True
        return False
    finally:
        probe.chmod(0o600)
        probe.unlink()


def atomic_write(path: Path, text: str) -> None:
    """Replace ``path`` by a file holding ``text`` in one step (temp file, os.replace)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f'.{path.name}.', suffix='.tmp')
    try:
        with os.fdopen(fd, 'w') as f:
            f.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class SimIioDevice:
    """The simulated sysfs folder (see the module for the layout)."""

    def __init__(self, root: str | Path, *, name: str = 'his_sim_daq',
                 device: str = 'iio:device0') -> None:
        self.root = Path(root)
        self.dir = self.root / device
        self.dir.mkdir(parents=True, exist_ok=True)
        self._inputs: dict[int, Converter] = {}
        self._outputs: dict[int, Converter] = {}
        self._counters: dict[int, tuple[Path, int | None]] = {}
        self._gpios: dict[str, Path] = {}
        self._faults: dict[Path, str] = {}
        self._saved: dict[Path, str] = {}
        self._pending: dict[Path, str] = {}
        self.last_problem = ''
        self._put(self.dir / 'name', name + '\n')

    # --- building --------------------------------------------------------------------------
    def add_input(self, k: int, converter: Converter = Converter(), volts: float = 0.0) -> Path:
        """An ADC channel K (raw, scale, offset) reading ``volts``; returns the raw file."""
        self._inputs[k] = converter
        self._put(self.dir / f'in_voltage{k}_scale', f'{converter.scale_mv!r}\n')
        self._put(self.dir / f'in_voltage{k}_offset', f'{converter.offset}\n')
        self.set_input_volts(k, volts)
        return self.input_file(k)

    def add_output(self, k: int, converter: Converter = BIPOLAR_DAC, volts: float = 0.0,
                   powerdown: bool = False) -> Path:
        """A DAC channel K (raw, scale, offset; a powerdown file reading 1 if asked) at
        ``volts``; returns the raw file."""
        self._outputs[k] = converter
        self._put(self.dir / f'out_voltage{k}_scale', f'{converter.scale_mv!r}\n')
        self._put(self.dir / f'out_voltage{k}_offset', f'{converter.offset}\n')
        self._put(self.output_file(k), f'{converter.code(volts)}\n')
        if powerdown:
            self._put(self.dir / f'out_voltage{k}_powerdown', '1\n')
        return self.output_file(k)

    def add_counter(self, k: int = 0, *, ceiling: int | None = None,
                    style: str = 'counter') -> Path:
        """An encoder count at 0: ``counter`` style is ``counter0/count<K>/count`` (with a
        ``ceiling`` file when given), ``iio`` style ``in_count<K>_raw`` in the device folder.
        With a ceiling the count wraps from ceiling to 0. Returns the count file."""
        if style == 'counter':
            folder = self.root / 'counter0' / f'count{k}'
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / 'count'
            if ceiling is not None:
                self._put(folder / 'ceiling', f'{ceiling}\n')
        elif style == 'iio':
            path = self.dir / f'in_count{k}_raw'
        else:
            raise ConfigError(f'counter style={style!r}: counter or iio')
        if ceiling is not None and ceiling < 1:
            raise ConfigError(f'ceiling={ceiling}: must be at least 1')
        self._counters[k] = (path, ceiling)
        self.set_count(k, 0)
        return path

    def add_gpio(self, name: str, value: bool = False, direction: str = 'out') -> Path:
        """A GPIO-like line ``gpio/<name>/value`` (and ``direction``); returns the value file."""
        folder = self.root / 'gpio' / name
        folder.mkdir(parents=True, exist_ok=True)
        self._put(folder / 'direction', direction + '\n')
        self._gpios[name] = folder / 'value'
        self._put(folder / 'value', '1\n' if value else '0\n')
        return folder / 'value'

    # --- paths -----------------------------------------------------------------------------
    def input_file(self, k: int) -> Path:
        return self.dir / f'in_voltage{k}_raw'

    def output_file(self, k: int) -> Path:
        return self.dir / f'out_voltage{k}_raw'

    def counter_file(self, k: int = 0) -> Path:
        return self._counters[k][0]

    def gpio_file(self, name: str) -> Path:
        return self._gpios[name]

    # --- the simulator's side ---------------------------------------------------------------
    def set_input_volts(self, k: int, volts: float) -> float:
        """Put ``volts`` on input K, quantised and saturated like the ADC; returns the volts
        the code stands for (what a reader should get)."""
        converter = self._inputs[k]
        raw = converter.code(volts)
        self._put(self.input_file(k), f'{raw}\n')
        return converter.volts(raw)

    def set_count(self, k: int, counts: int) -> int:
        """Set encoder K to a running total of ``counts``; a counter with a ceiling shows it
        wrapped into 0..ceiling. Returns the code written."""
        path, ceiling = self._counters[k]
        raw = counts % (ceiling + 1) if ceiling is not None else counts
        self._put(path, f'{raw}\n')
        return raw

    def set_gpio(self, name: str, value: bool) -> None:
        """Drive a line the simulator owns (a fault or ready input of the drivers)."""
        self._put(self._gpios[name], '1\n' if value else '0\n')

    def read_output(self, k: int) -> OutputReading:
        """What a driver wrote to output K; never raises (a simulator must keep running)."""
        converter = self._outputs[k]
        try:
            text = self.output_file(k).read_text().strip()
        except OSError as exc:
            return self._problem(OutputReading(None, None, f'{self.output_file(k)}: {exc}'))
        try:
            raw = int(text)
        except ValueError:
            return self._problem(OutputReading(
                None, None, f'{self.output_file(k)}: not a code: {text[:40]!r}'))
        if not converter.raw_min <= raw <= converter.raw_max:
            return self._problem(OutputReading(
                None, raw, f'{self.output_file(k)}: code {raw} outside '
                f'{converter.raw_min}..{converter.raw_max}'))
        self.last_problem = ''
        return OutputReading(converter.volts(raw), raw)

    def output_volts(self, k: int) -> float | None:
        """Output K in volts, or None (the reason in ``last_problem``)."""
        return self.read_output(k).volts

    def gpio(self, name: str) -> bool | None:
        """A line's level as a driver left it, or None (the reason in ``last_problem``)."""
        path = self._gpios[name]
        try:
            text = path.read_text().strip()
        except OSError as exc:
            self.last_problem = f'{path}: {exc}'
            return None
        if text not in ('0', '1'):
            self.last_problem = f'{path}: not 0 or 1: {text[:40]!r}'
            return None
        self.last_problem = ''
        return text == '1'

    # --- faults ----------------------------------------------------------------------------
    def inject(self, path: Path, fault: str) -> None:
        """Break one file (see :data:`FAULTS`) until :meth:`heal`."""
        if fault not in FAULTS:
            raise ConfigError(f'fault={fault!r}: one of {", ".join(FAULTS)}')
        if path in self._faults:
            self.heal(path)
        self._saved[path] = path.read_text()
        self._faults[path] = fault
        if fault == 'missing':
            path.unlink()
        elif fault == 'garbage':
            atomic_write(path, 'garbage\n')
        elif fault == 'unreadable':
            path.chmod(stat.S_IWUSR)
        elif fault == 'unwritable':
            path.chmod(stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH)
        else:
            path.unlink()
            path.mkdir()

    def heal(self, path: Path) -> None:
        """Undo a fault. The file comes back with what the simulator put meanwhile, else with
        its value before the fault, except where a driver has written it since (a chmod
        fault, garbage overwritten): that is kept."""
        fault = self._faults.pop(path, None)
        if fault is None:
            return
        saved = self._saved.pop(path, '')
        pending = self._pending.pop(path, None)
        if fault == 'directory':
            shutil.rmtree(path)
        elif fault in ('unreadable', 'unwritable'):
            path.chmod(0o644)
        if pending is not None:
            atomic_write(path, pending)
        elif fault in ('missing', 'directory'):
            atomic_write(path, saved)
        elif fault == 'garbage' and path.read_text() == 'garbage\n':
            atomic_write(path, saved)

    def _put(self, path: Path, text: str) -> None:
        if path in self._faults:
            self._pending[path] = text
        else:
            atomic_write(path, text)

    def _problem(self, reading: OutputReading) -> OutputReading:
        self.last_problem = reading.problem
        return reading


def rig_device(root: str | Path) -> SimIioDevice:
    """The rig's simulated I/O: ADC inputs LVDT_LEFT, LVDT_RIGHT, PRESSURE_1, PRESSURE_2,
    LOAD_CELL (+-10.24 V, 16-bit signed), DAC outputs SPEED_COMMAND and ROLL_ACTUATOR (+-10 V
    bipolar 16-bit), the motor's encoder (counter subsystem, 32-bit wrap) and the drive's
    enable and fault lines."""
    dev = SimIioDevice(root)
    for k in (LVDT_LEFT, LVDT_RIGHT, PRESSURE_1, PRESSURE_2, LOAD_CELL):
        dev.add_input(k)
    for k in (SPEED_COMMAND, ROLL_ACTUATOR):
        dev.add_output(k)
    dev.add_counter(MOTOR_COUNTER, ceiling=(1 << 32) - 1)
    dev.add_gpio(DRIVE_ENABLE, False, 'out')
    dev.add_gpio(DRIVE_FAULT, False, 'in')
    return dev
