"""Linux IIO ADC reader: one voltage channel through sysfs, no ROS, no clock."""
from __future__ import annotations

import math
from pathlib import Path

from his_control.core.errors import ConfigError, SampleError
from his_control.io.serial_daq import parse_number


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
            value = float(parse_number(text.strip()))
        except (OSError, ValueError) as exc:
            self.read_errors += 1
            raise SampleError(f'iio: cannot read {self._path}: {exc}') from None
        return (value + self.offset) * self.scale_mv / 1000.0


def _first_existing(d: Path, *names: str) -> Path | None:
    return next((d / n for n in names if (d / n).exists()), None)


def _read_number(path: Path) -> float:
    try:
        return parse_number(path.read_text().strip())
    except (OSError, ValueError) as exc:
        raise ConfigError(f'iio: cannot read a number from {path}: {exc}') from None
