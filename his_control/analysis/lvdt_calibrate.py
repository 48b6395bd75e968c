"""``his_lvdt_calibrate``: calibrate one LVDT from measured points and write the driver's
parameter file with the new calibration.

The points come from the LVDT's IIO channel (``--iio-dir``/``--channel``, default the
node's ``iio.*`` in ``--config``; each point the mean of ``--samples`` readings) at
positions the operator sets: ``--positions 0,5,10,-5,-10`` prompts "move to X mm, press
Enter" for each, ``--yes`` reads the positions from stdin instead, one a line, each measured
as its line arrives (a script, a gauge-block sequence). ``--points-file`` takes points
already measured (``volts,position`` a line). Positions are in ``--units`` (mm default).

The fit (:func:`his_control.core.lvdt.fitting.fit_calibration`) and the driver's own
checks decide; a table (position, volts, fit, residual) is printed, and with ``--output`` a
copy of ``--config`` with the node's calibration replaced is written
(:mod:`his_control.core.lvdt.calibration_file`: never over an existing file unless
``--force``, which keeps a timestamped backup). Exit 0 on success, 1 when a check fails or a
point cannot be measured (nothing written), 2 on bad arguments or files. No ROS needed.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import IO, Sequence

import numpy as np

from his_control import __version__
from his_control.core.errors import ConfigError, HisControlError, SampleError
from his_control.core.lvdt.calibration_file import write_calibration_config
from his_control.core.lvdt.fitting import (CalibrationFit, FitLimits, check_fit_for_driver,
                                           fit_calibration)
from his_control.core.lvdt.params import LvdtDriverParams
from his_control.core.params import from_flat, load_node_yaml
from his_control.io.iio import IioReader
from his_control.resources import config_path

PROG = 'his_lvdt_calibrate'
UNITS = {'mm': 1e-3, 'm': 1.0, 'um': 1e-6}
#: A point is not measured when more than this fraction of its readings fail.
MAX_FAILED_FRACTION = 0.1


class _Bad(Exception):
    """A bad argument or file: exit 2."""


def _positions(text: str, scale: float) -> list[float]:
    try:
        values = [float(p) * scale for p in text.split(',') if p.strip()]
    except ValueError:
        raise _Bad(f'--positions {text!r}: expected numbers separated by commas') from None
    if not values or not all(math.isfinite(v) for v in values):
        raise _Bad(f'--positions {text!r}: expected finite numbers')
    return values


def read_points_file(path: Path, scale: float) -> tuple[list[float], list[float]]:
    """``volts,position`` a line (position times ``scale`` in m); blank lines, ``#``
    comments and a header line are skipped. _Bad naming the line."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise _Bad(f'--points-file {path}: {getattr(exc, "strerror", None) or exc}') from None
    volts: list[float] = []
    positions: list[float] = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        cells = [c.strip() for c in line.replace(';', ',').split(',')]
        try:
            if len(cells) != 2:
                raise ValueError
            v, z = float(cells[0]), float(cells[1]) * scale
        except ValueError:
            if not volts and not any(ch.isdigit() for ch in line):
                continue       # a header
            raise _Bad(f'--points-file {path} line {n}: expected volts,position') from None
        volts.append(v)
        positions.append(z)
    return volts, positions


def measure(reader: IioReader, samples: int, rate_hz: float) -> tuple[float, float]:
    """Mean and standard deviation (V) of ``samples`` readings ``1 / rate_hz`` apart;
    SampleError when more than a tenth of them fail."""
    got: list[float] = []
    failed = 0
    last = ''
    while len(got) < samples:
        try:
            got.append(reader.read_volts())
        except SampleError as exc:
            failed += 1
            last = str(exc)
            if failed > MAX_FAILED_FRACTION * samples:
                raise SampleError(f'{failed} of {len(got) + failed} readings failed ({last})')
        time.sleep(1.0 / rate_hz)
    arr = np.asarray(got)
    return float(arr.mean()), float(arr.std())


def _table(fit: CalibrationFit, unit: str, scale: float) -> list[str]:
    lines = [f'{"position " + unit:>14} {"volts V":>12} {"fit " + unit:>12} '
             f'{"residual mm":>12}']
    for v, z, r in zip(fit.volts, fit.positions_m, fit.residuals_m):
        lines.append(f'{z / scale:14.6g} {v:12.6f} {(z + r) / scale:12.6g} {r * 1e3:+12.4f}')
    lines.append(f'residual max {fit.max_residual_m * 1e3:.4f} mm, rms '
                 f'{fit.rms_residual_m * 1e3:.4f} mm over {len(fit.volts)} points')
    return lines


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split('\n')[0])
    p.add_argument('--node', required=True, help='the driver node: lvdt_left or lvdt_right')
    p.add_argument('--config', default='lvdt_driver.yaml',
                   help='the driver\'s parameter file (default: the shipped one)')
    p.add_argument('--output', type=Path, default=None,
                   help='a new file for the calibrated configuration (nothing written '
                   'without it)')
    p.add_argument('--force', action='store_true',
                   help='replace an existing --output (a timestamped backup is kept)')
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument('--positions', help='positions to measure at, comma separated, in '
                     '--units: prompts for each')
    src.add_argument('--yes', action='store_true',
                     help='no prompts: positions from stdin, one a line, each measured as '
                     'it is read')
    src.add_argument('--points-file', type=Path,
                     help='points already measured: volts,position a line')
    p.add_argument('--units', choices=sorted(UNITS), default='mm', help='of the positions')
    p.add_argument('--iio-dir', default=None, help='IIO device folder (default: the node\'s '
                   'iio.device_dir)')
    p.add_argument('--channel', type=int, default=None,
                   help='K of in_voltage<K>_raw (default: the node\'s iio.channel)')
    p.add_argument('--samples', type=int, default=100, help='readings averaged per point')
    p.add_argument('--sample-rate-hz', type=float, default=200.0,
                   help='how fast the readings of a point are taken')
    p.add_argument('--order', type=int, default=1,
                   help='1: linear (gain, offset); 2..7: polynomial')
    p.add_argument('--max-residual-m', type=float, default=FitLimits().max_residual_m)
    p.add_argument('--max-rms-m', type=float, default=FitLimits().max_rms_m)
    p.add_argument('--min-span', type=float, default=FitLimits().min_span_fraction,
                   help='warn when the points span less than this fraction of the stroke')
    return p


def _collect(args: argparse.Namespace, driver: LvdtDriverParams, scale: float,
             stdin: IO[str], out: IO[str]) -> tuple[list[float], list[float]]:
    """The measured points (volts, m): from the file, or from the IIO channel."""
    if args.points_file is not None:
        return read_points_file(args.points_file, scale)
    if args.samples < 1 or not (math.isfinite(args.sample_rate_hz) and
                                args.sample_rate_hz > 0.0):
        raise _Bad('--samples must be at least 1 and --sample-rate-hz positive')
    try:
        reader = IioReader(args.iio_dir or driver.iio.device_dir,
                           driver.iio.channel if args.channel is None else args.channel)
    except ConfigError as exc:
        raise _Bad(str(exc)) from None
    planned = _positions(args.positions, scale) if args.positions is not None else None
    volts: list[float] = []
    positions: list[float] = []
    k = 0
    while True:
        if planned is not None:
            if k == len(planned):
                break
            z = planned[k]
            out.write(f'move to {z / scale:g} {args.units}, press Enter ')
            out.flush()
            if not stdin.readline():
                raise _Bad('stdin ended before every position was measured: nothing '
                           'written')
        else:
            line = stdin.readline()
            if not line:
                break
            if not line.strip() or line.lstrip().startswith('#'):
                continue
            try:
                z = float(line) * scale
            except ValueError:
                raise _Bad(f'stdin line {line.strip()[:40]!r}: expected a position') from None
            if not math.isfinite(z):
                raise _Bad(f'stdin position {line.strip()!r}: not finite')
        mean, std = measure(reader, args.samples, args.sample_rate_hz)
        out.write(f'{z / scale:g} {args.units}: {mean:.6f} V (std {std:.2g} V, '
                  f'{args.samples} readings)\n')
        volts.append(mean)
        positions.append(z)
        k += 1
    return volts, positions


def main(argv: Sequence[str] | None = None, stdin: IO[str] | None = None,
         stdout: IO[str] | None = None) -> int:
    """CLI entry point; returns the exit code (module doc)."""
    stdin = stdin or sys.stdin
    out = stdout or sys.stdout
    args = _parser().parse_args(argv)
    scale = UNITS[args.units]
    try:
        try:
            config = config_path(args.config)
            driver = from_flat(LvdtDriverParams, load_node_yaml(config, args.node,
                                                                warn=lambda _: None))
            limits = FitLimits(order=args.order, max_residual_m=args.max_residual_m,
                               max_rms_m=args.max_rms_m, stroke_m=driver.stroke_m,
                               min_span_fraction=args.min_span)
        except ConfigError as exc:
            raise _Bad(str(exc)) from None
        if args.output is not None and args.output.exists() and not args.force:
            raise _Bad(f'--output {args.output} exists: name a new file (or --force, which '
                       'keeps a backup of the old one)')
        volts, positions = _collect(args, driver, scale, stdin, out)
        fit = fit_calibration(volts, positions, limits)
        calibration = check_fit_for_driver(fit, driver.calibration, driver.stroke_m)
    except _Bad as exc:
        print(f'{PROG}: {exc}', file=sys.stderr)
        return 2
    except SampleError as exc:
        print(f'{PROG}: check failed, nothing written: {exc}', file=sys.stderr)
        return 1
    for line in _table(fit, args.units, scale):
        out.write(line + '\n')
    for note in fit.warnings:
        out.write(f'warning: {note}\n')
    if calibration.model == 'linear':
        out.write(f'{args.node}: calibration.model linear, gain_m_per_v '
                  f'{calibration.gain_m_per_v!r}, offset_v {calibration.offset_v!r}\n')
    else:
        out.write(f'{args.node}: calibration.model polynomial, polynomial_v_to_m '
                  f'{calibration.polynomial_v_to_m!r}\n')
    if args.output is None:
        out.write('no --output: nothing written\n')
        return 0
    try:
        written = write_calibration_config(config, args.node, fit, args.output,
                                           tool=f'{PROG} {__version__}', force=args.force)
    except SampleError as exc:
        print(f'{PROG}: check failed, nothing written: {exc}', file=sys.stderr)
        return 1
    except HisControlError as exc:
        print(f'{PROG}: {exc}', file=sys.stderr)
        return 2
    kept = f' (the old one kept as {written.backup})' if written.backup else ''
    out.write(f'wrote {written.path}{kept}\n')
    if not written.comments_kept:
        out.write(f'note: the comments and layout of {config} could not be kept\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
