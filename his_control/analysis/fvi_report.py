"""``his_fvi_analyze``: the FVI analysis path -- points, fit, model file, Bode plot, report.

The ``fvi_sweep`` node calls :func:`write_results` when a sweep ends; this tool redoes the same
from a saved run folder (``points.csv``, optionally ``raw.npz`` to re-estimate the points from
the time series, and ``params.yaml``, the configuration that ran)::

    his_fvi_analyze bags/fvi/20250101_120000 --units paper --reference models/paper_t0.yaml

The tool writes into a new folder (default ``<run>/analysis``, or the first free
``analysis_N``; ``--out`` onto a folder that holds anything, the run's own included, is
refused): a sweep's results are never overwritten. A model is refused (exit 2, one line,
nothing written) when a point is below ``fit.min_coherence`` / ``fit.min_snr_db``, the orders
are over-parameterised or the fit is unstable, unless asked for (``--allow-unstable``,
``--allow-overparameterised``, ``--min-coherence``, ``--min-snr-db``).

Files of a run folder:

``points.csv``  one row per line: ``segment, f_hz, re, im, magnitude, phase_deg, std,
                coherence, snr_db, input_amplitude, output_amplitude, periods, samples,
                kind``; the response in SI (rad per N·m), ``std`` its complex standard
                uncertainty, ``kind`` the segment's (``probe`` points are not fitted)
``raw.npz``     stamps (ns) and values of the input (held command or measured moment, N·m),
                the measured roll (rad), the commands, and the plan (windows, lines)
``params.yaml`` the sweep's parameters (``fvi_sweep: ros__parameters:``)
``model.yaml``  the identified model (project model format, fit metrics in the extra keys,
                the resonance with its standard uncertainties)
``bode.png``    measured points with error bars, the fit, the reference model if any
``report.md``   the fit, poles, the resonance and how well it is known, every point's
                coherence, SNR and uncertainty, the stages (ranging, refinement), and the
                comparison with the reference

The fit takes the points of every segment but the probe's (their ``kind``), less those below
``fit.min_coherence`` / ``fit.min_snr_db`` (:mod:`his_control.core.fvi.quality`).
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from his_control.analysis.output_dir import make_output_dir, plan_output_dir
from his_control.core.errors import HisControlError, ModelError
from his_control.core.fvi import (PROBE, UNITS, ExcitationPlan, FrfPoint, FviParams,
                                  FviSession, Resonance, Segment, Signal, below_thresholds,
                                  estimate_segment, fit_candidates, fit_frf, resonance,
                                  response_std)
from his_control.core.model_io import INPUT_UNITS, OUTPUT_UNITS, PlantModel, dump_model, \
    load_model
from his_control.core.params import from_flat, load_node_yaml, to_flat
from his_control.core.tf_fit import FitParams, FitResult
from his_control.resources import config_path
from his_control.analysis.plotting import pyplot

NODE = 'fvi_sweep'
#: The node's own parameters in a run's ``params.yaml`` (its topics, message intake, output
#: folder and start-up: :class:`his_control.ros.fvi_sweep.FviSweepParams`). The analysis does
#: not use them: it reads them as they are and writes them back beside its own.
NODE_ONLY = ('future_stamp_tolerance_s', 'roll_topic', 'roll_type', 'roll_joint',
             'input_topic', 'input_joint', 'output_dir', 'autostart')
CSV_FIELDS = ('segment', 'f_hz', 're', 'im', 'magnitude', 'phase_deg', 'std', 'coherence',
              'snr_db', 'input_amplitude', 'output_amplitude', 'periods', 'samples', 'kind')
#: How the resonance's uncertainty is obtained (report, model.yaml).
UNCERTAINTY_METHOD = ('linearised fit covariance: (J^T J)^-1 times the reduced chi-square, '
                      'through w_n = sqrt(a0), zeta = a1 / (2 sqrt(a0)) (or the least damped '
                      'pole pair)')
#: Data units of points.csv and raw.npz.
SI = ('N*m', 'rad')


# --- points ----------------------------------------------------------------------------------

def write_points_csv(path: str | Path, points: Sequence[FrfPoint]) -> None:
    """One row per point, SI units, full float precision (repr)."""
    with open(path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(CSV_FIELDS)
        for p in points:
            w.writerow([p.segment, repr(p.f_hz), repr(p.g.real), repr(p.g.imag),
                        repr(p.magnitude), repr(p.phase_deg), repr(p.std), repr(p.coherence),
                        repr(p.snr_db), repr(p.input_amplitude), repr(p.output_amplitude),
                        p.periods, p.samples, p.kind])


def read_points_csv(path: str | Path) -> list[FrfPoint]:
    """Read ``points.csv``; needs ``f_hz, re, im`` (``std`` etc. optional); ModelError."""
    path = Path(path)
    try:
        with open(path, newline='') as f:
            rows = list(csv.DictReader(f))
    except OSError as exc:
        raise ModelError(f'cannot read points file {path}: {exc.strerror}') from None
    if not rows:
        raise ModelError(f'points file {path} holds no points')
    missing = [k for k in ('f_hz', 're', 'im') if k not in rows[0]]
    if missing:
        raise ModelError(f'points file {path}: missing column(s) {", ".join(missing)}')
    out = []
    for i, r in enumerate(rows, start=2):
        try:
            def num(key: str, default: float = math.nan) -> float:
                value = r.get(key)
                return float(value) if value not in (None, '') else default
            point = FrfPoint(
                f_hz=num('f_hz'), g=complex(num('re'), num('im')), std=num('std'),
                coherence=num('coherence'), input_amplitude=num('input_amplitude'),
                output_amplitude=num('output_amplitude'), periods=int(num('periods', 0)),
                samples=int(num('samples', 0)), segment=int(num('segment', 0)),
                kind=str(r.get('kind') or ''))
        except (ValueError, OverflowError) as exc:
            raise ModelError(f'points file {path}, line {i}: {_short(str(exc))}') from None
        why = unusable_point(point)
        if why:
            raise ModelError(f'points file {path}, line {i}: {why}')
        out.append(point)
    return out


def _short(text: str, n: int = 100) -> str:
    text = ' '.join(text.split())
    return text if len(text) <= n else text[:n - 3] + '...'


def unusable_point(p: FrfPoint) -> str:
    """Why a point cannot be used at all (not a measurement); '' when it can."""
    if not (math.isfinite(p.f_hz) and p.f_hz > 0.0):
        return f'f_hz={p.f_hz!r}: a frequency must be positive and finite'
    if not (math.isfinite(p.g.real) and math.isfinite(p.g.imag)):
        return 're, im: the response must be finite'
    if p.g == 0:
        return 're, im: a response of exactly zero is no measurement'
    if not (math.isnan(p.std) or (math.isfinite(p.std) and p.std >= 0.0)):
        return f'std={p.std!r}: an uncertainty must be positive (or left empty)'
    if not (math.isnan(p.coherence) or 0.0 <= p.coherence <= 1.0 + 1e-9):
        return f'coherence={p.coherence!r}: must be between 0 and 1 (or left empty)'
    return ''


def failed_points(points: Sequence[FrfPoint], params: FitParams) -> list[tuple[FrfPoint, str]]:
    """The points below the quality thresholds of ``params``, each with why
    (:func:`his_control.core.fvi.below_thresholds`)."""
    return below_thresholds(points, params)


def fit_points(points: Sequence[FrfPoint], params: FitParams) -> FitResult:
    """Fit the points (SI) with ``params``; weights from their uncertainties when known
    (:func:`his_control.core.fvi.fit_frf`)."""
    return fit_frf(points, params)


# --- raw time series -------------------------------------------------------------------------

@dataclass
class RawRecord:
    """A sweep's time series and plan, as saved in ``raw.npz``.

    ``moment``: the FRF's input (N·m, read by its ``kind``); ``roll`` (rad); ``commands``: the
    moment published (N·m, held).
    """

    plan: ExcitationPlan
    plan_start_ns: int
    moment: Signal
    roll: Signal
    commands: Signal
    params_yaml: str = ''


def save_raw(path: str | Path, session: FviSession, params_yaml: str = '') -> None:
    """Save the session's records and plan (``numpy.savez_compressed``)."""
    segs = session.plan.segments
    lines = [np.asarray(s.lines_hz) for s in segs]
    it, iv = session.moment.arrays()
    ot, ov = session.roll.arrays()
    ct, cv = session.commands.arrays()
    np.savez_compressed(
        path, input_kind=np.array(session.moment.kind), input_t_ns=it, input_value=iv,
        output_t_ns=ot, output_value=ov, command_t_ns=ct, command_value=cv,
        plan_kind=np.array(session.plan.kind),
        plan_start_ns=np.int64(session.plan_start_ns if session.plan_start_ns is not None
                               else -1),
        sample_rate_hz=np.float64(session.plan.sample_rate_hz),
        seg_kind=np.array([s.kind for s in segs]),
        seg_line_count=np.array([len(x) for x in lines], dtype=np.int64),
        seg_lines_hz=np.concatenate(lines) if lines else np.zeros(0),
        seg_amplitudes_nm=np.concatenate([np.asarray(s.amplitudes_nm) for s in segs]),
        seg_phases_rad=np.concatenate([np.asarray(s.phases_rad) for s in segs]),
        seg_base_hz=np.array([s.base_hz for s in segs]),
        seg_int=np.array([[s.periods, s.samples, s.start_ns, s.ramp_ns, s.window_start_ns,
                           s.window_end_ns, s.end_ns] for s in segs], dtype=np.int64),
        params_yaml=np.array(params_yaml))


#: What reading a damaged or foreign archive can raise (numpy, zipfile, zlib).
_ARCHIVE_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)


def load_npz(path: str | Path, what: str = 'raw record') -> Any:
    """Open a numpy archive (.npz) without pickles; ModelError (one line) when it is not one.

    ``np.load`` of anything else tries a pickle and tells the user to load it unsafely: the
    file's first bytes are checked first.
    """
    path = Path(path)
    try:
        with open(path, 'rb') as f:
            magic = f.read(4)
    except OSError as exc:
        raise ModelError(f'cannot read {what} {path}: {exc.strerror}') from None
    if magic != b'PK\x03\x04':
        raise ModelError(f'{what} {path} is not a numpy archive (.npz, as the sweep writes '
                         'raw.npz)')
    try:
        z = np.load(path, allow_pickle=False)
    except _ARCHIVE_ERRORS as exc:
        raise ModelError(f'{what} {path} is not a readable numpy archive: '
                         f'{_short(str(exc)) or type(exc).__name__}') from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ModelError(f'{what} {path} is not a numpy archive (.npz)')
    return z


def load_raw(path: str | Path) -> RawRecord:
    """Read ``raw.npz`` back; ModelError when it is not one."""
    z = load_npz(path)
    try:
        counts = z['seg_line_count']
        edges = np.r_[0, np.cumsum(counts)]
        segs = []
        for i, ints in enumerate(z['seg_int']):
            sl = slice(int(edges[i]), int(edges[i + 1]))
            segs.append(Segment(
                i, str(z['seg_kind'][i]), tuple(map(float, z['seg_lines_hz'][sl])),
                tuple(map(float, z['seg_amplitudes_nm'][sl])),
                tuple(map(float, z['seg_phases_rad'][sl])), float(z['seg_base_hz'][i]),
                *(int(v) for v in ints)))
        plan = ExcitationPlan(str(z['plan_kind']), tuple(segs), float(z['sample_rate_hz']))

        def signal(kind: str, prefix: str) -> Signal:
            return Signal(kind, [int(v) for v in z[prefix + '_t_ns']],
                          [float(v) for v in z[prefix + '_value']])

        return RawRecord(plan, int(z['plan_start_ns']), signal(str(z['input_kind']), 'input'),
                         signal('sampled', 'output'), signal('held', 'command'),
                         str(z['params_yaml']))
    except KeyError as exc:
        raise ModelError(f'raw record {path}: missing array {_short(str(exc))}') from None
    except (IndexError, TypeError, *_ARCHIVE_ERRORS) as exc:
        raise ModelError(f'raw record {path} is damaged: '
                         f'{_short(str(exc)) or type(exc).__name__}') from None
    finally:
        z.close()


def points_from_raw(raw: RawRecord) -> list[FrfPoint]:
    """Re-estimate every segment's points from the time series (the node's own estimator)."""
    if raw.plan_start_ns < 0:
        raise ModelError('the raw record has no excitation (the sweep never started)')
    out: list[FrfPoint] = []
    for seg in raw.plan.segments:
        w1 = raw.plan_start_ns + seg.window_end_ns
        if not raw.roll.t_ns or raw.roll.t_ns[-1] < w1:
            break  # an aborted sweep: later windows are incomplete
        out.extend(estimate_segment(seg, raw.plan_start_ns, raw.moment, raw.roll))
    return out


# --- results ---------------------------------------------------------------------------------

def coefficient_errors(model: PlantModel, reference: PlantModel) -> dict[str, float] | None:
    """Relative errors (%) of the monic coefficients, in the reference's units (same orders)."""
    fitted = PlantModel.from_si(model.si(), reference.input_unit, reference.output_unit)
    if len(fitted.tf.num) != len(reference.tf.num) or \
            len(fitted.tf.den) != len(reference.tf.den):
        return None
    out: dict[str, float] = {}
    m = len(reference.tf.num) - 1
    for k, (a, b) in enumerate(zip(fitted.tf.num, reference.tf.num)):
        out[f'b{m - k}'] = 100.0 * (a / b - 1.0) if b != 0 else math.nan
    n = len(reference.tf.den) - 1
    for k, (a, b) in enumerate(zip(fitted.tf.den[1:], reference.tf.den[1:]), start=1):
        out[f'a{n - k}'] = 100.0 * (a / b - 1.0) if b != 0 else math.nan
    return out


def bode_plot(path: str | Path, points: Sequence[FrfPoint], model: PlantModel | None,
              reference: PlantModel | None, units: tuple[str, str] = SI,
              title: str = 'Forced vibration identification') -> None:
    """Magnitude (dB) and phase (deg) of the points (error bars: 2 u), fit and reference;
    the probe's points (not fitted) apart."""
    plt = pyplot()

    scale = INPUT_UNITS[units[0]] / OUTPUT_UNITS[units[1]]  # SI gain -> requested units
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(8, 7))
    probe = [p for p in points if p.kind == PROBE]
    for group, fmt, label in ((fit_candidates(points), 'o', 'measured'),
                              (probe, 's', 'probe (not fitted)')):
        if not group:
            continue
        hollow = group is probe
        group = sorted(group, key=lambda p: p.f_hz)
        f = np.array([p.f_hz for p in group])
        g = np.array([p.g for p in group]) * scale
        std = np.array([p.std for p in group]) * scale
        mag = 20 * np.log10(np.abs(g))
        # 2 u in dB: 20 log10(1 + 2u/|G|) (upper), clipped below at a tenth of |G|.
        up = 20 * np.log10(1 + 2 * std / np.abs(g))
        down = -20 * np.log10(np.clip(1 - 2 * std / np.abs(g), 0.1, None))
        ax_m.errorbar(f, mag, yerr=[down, up], fmt=fmt, ms=4, capsize=2, label=label,
                      mfc='none' if hollow else None)
        ax_p.plot(f, np.degrees(np.unwrap(np.angle(g))), fmt, ms=4, label=label)
    f = np.array([p.f_hz for p in points])
    fmin, fmax = float(np.min(f)), float(np.max(f))
    grid = np.geomspace(fmin / 1.5, fmax * 1.5, 400)
    for m, style, label in ((model, '-', 'fit'), (reference, '--', 'reference')):
        if m is None:
            continue
        resp = m.si().freqresp(2 * np.pi * grid) * scale
        ax_m.plot(grid, 20 * np.log10(np.abs(resp)), style, label=label)
        ax_p.plot(grid, np.degrees(np.unwrap(np.angle(resp))), style, label=label)
    ax_m.set_ylabel(f'magnitude (dB of {units[1]} per {units[0]})')
    ax_p.set_ylabel('phase (deg)')
    ax_p.set_xlabel('frequency (Hz)')
    for ax in (ax_m, ax_p):
        ax.set_xscale('log')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend()
    ax_m.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@dataclass
class Results:
    """What :func:`write_results` produced.

    ``refused``: why no model.yaml was written ('' when it was): too few points, points below
    the quality thresholds, an over-parameterised or unstable fit. ``fit`` is kept even then
    (the report shows it, marked refused); ``model`` is None. ``failed``: the points below
    the thresholds, each with why. ``resonance``: the fit's, with its standard
    uncertainties (None without a fit or a resonance).
    """

    folder: Path
    fit: FitResult | None
    model: PlantModel | None
    errors: dict[str, float] | None
    files: dict[str, Path]
    refused: str = ''
    failed: list[tuple[FrfPoint, str]] = field(default_factory=list)
    resonance: Resonance | None = None


@dataclass
class Analysis:
    """The fit of a set of points and its verdict, before anything is written."""

    fit: FitResult | None
    model: PlantModel | None
    errors: dict[str, float] | None
    refused: str
    failed: list[tuple[FrfPoint, str]]
    report: str
    resonance: Resonance | None = None


def _params_yaml(params: FviParams, node_only: Mapping[str, Any] | None = None) -> str:
    values = {**to_flat(params), **(node_only or {})}
    return yaml.safe_dump({NODE: {'ros__parameters': values}}, sort_keys=False)


def _fmt_poly(coefs: Sequence[float]) -> str:
    n = len(coefs) - 1
    terms = []
    for k, c in enumerate(coefs):
        p = n - k
        terms.append(f'{c:.6g}' + ('' if p == 0 else ' s' if p == 1 else f' s^{p}'))
    return ' + '.join(terms).replace('+ -', '- ')


def resonance_extra(res: Resonance | None) -> dict[str, Any]:
    """The resonance for a model file's extra keys (Hz, damping ratio, standard
    uncertainties) and how they were obtained; empty without one."""
    if res is None:
        return {}
    return {'resonance_hz': float(res.f_hz), 'resonance_hz_std': float(res.f_std_hz),
            'damping_ratio': float(res.zeta), 'damping_ratio_std': float(res.zeta_std),
            'uncertainty_method': UNCERTAINTY_METHOD}


def _pct(x: float) -> str:
    return f'{100 * x:.3g} %' if math.isfinite(x) else 'unknown'


def resonance_lines(fit: FitResult, res: Resonance | None,
                    points: Sequence[FrfPoint]) -> list[str]:
    """How well the fit knows the plant: the resonance with its uncertainties, and the
    largest uncertainty of the fitted response over the fitted points' band."""
    lines = ['## How well the fit knows the plant', '']
    if res is None:
        lines += ['The fit has no resonance (no complex pole pair).', '']
    else:
        lines += ['| | value | standard uncertainty (k = 1) | relative | expanded (k = 2) |',
                  '|---|---|---|---|---|',
                  f'| natural frequency f_n (Hz) | {res.f_hz:.6g} | {res.f_std_hz:.3g} | '
                  f'{_pct(res.wn_rel)} | {_pct(2 * res.wn_rel)} |',
                  f'| damping ratio zeta | {res.zeta:.5g} | {res.zeta_std:.3g} | '
                  f'{_pct(res.zeta_rel)} | {_pct(2 * res.zeta_rel)} |', '',
                  f'Uncertainties by {UNCERTAINTY_METHOD}: cheap enough for the sweep to '
                  'judge each refinement pass while it runs, and accurate while they are '
                  'small (a Monte-Carlo over the points would refit hundreds of times for '
                  'the same figure); the reduced chi-square scaling widens them when the '
                  'model does not fit the points within their uncertainties.', '']
    f = np.array(sorted(p.f_hz for p in points))
    if f.size:
        grid = np.geomspace(float(f[0]), float(f[-1]), 200)
        rel = response_std(fit, 2 * np.pi * grid) / np.abs(fit.tf.freqresp(2 * np.pi * grid))
        if np.any(np.isfinite(rel)):
            k = int(np.nanargmax(rel))
            lines += [f'The fitted response\'s standard uncertainty over {grid[0]:.3g}-'
                      f'{grid[-1]:.3g} Hz: at most {_pct(float(rel[k]))} of |G| (at '
                      f'{grid[k]:.3g} Hz), median {_pct(float(np.nanmedian(rel)))}.', '']
    return lines


def points_table(points: Sequence[FrfPoint], failed: Sequence[tuple[FrfPoint, str]],
                 units: tuple[str, str]) -> list[str]:
    """Every point with its quality: coherence, SNR, relative uncertainty, and whether it
    was fitted (a probe's never is)."""
    scale = INPUT_UNITS[units[0]] / OUTPUT_UNITS[units[1]]
    why = {id(p): w for p, w in failed}
    lines = ['## Points', '',
             'Each line: the moment amplitude it was measured at, the response G, its '
             'relative standard uncertainty u(G) / magnitude, SNR = 20 log10(magnitude / '
             'u(G)) and the coherence over the periods.', '',
             f'| segment | kind | f (Hz) | moment (N*m) | magnitude ({units[1]} per '
             f'{units[0]}) | phase (deg) | u(G) / magnitude (%) | SNR (dB) | coherence | '
             'fitted |', '|---|---|---|---|---|---|---|---|---|---|']
    for p in points:
        fitted = 'no: probe' if p.kind == PROBE else \
            (f'no: {why[id(p)]}' if id(p) in why else 'yes')
        rel = 100 * p.std / p.magnitude if math.isfinite(p.std) else math.nan
        lines.append(f'| {p.segment + 1} | {p.kind or "-"} | {p.f_hz:.6g} | '
                     f'{p.input_amplitude:.4g} | {p.magnitude * scale:.5g} | '
                     f'{p.phase_deg:.2f} | {rel:.3g} | {p.snr_db:.1f} | {p.coherence:.4f} | '
                     f'{fitted} |')
    lines.append('')
    return lines


def analyse_points(points: Sequence[FrfPoint], params: FviParams,
                   reference: PlantModel | None = None, note: str = '',
                   stages: Sequence[str] = ()) -> Analysis:
    """Fit the points and judge the fit; the report text. Writes nothing.

    The probe's points (kind ``probe``) are reported, never fitted. Points below
    ``fit.min_coherence`` or ``fit.min_snr_db`` are left out of the fit (the
    report lists them and why). The model is refused (``Analysis.refused`` says why,
    ``model`` None) when there are no points to fit, when half of them or more are below the
    thresholds (a sweep of noise, a rig that did not answer), when the orders have more
    coefficients than the good points can check (unless ``fit.allow_overparameterised``) or
    when the fit is unstable (unless ``fit.allow_unstable``). ``stages``: what the sweep's
    stages did (ranging, refinement), one paragraph each.
    """
    fp = params.fit
    units = UNITS[params.model_units]
    fit: FitResult | None = None
    model: PlantModel | None = None
    errors = None
    refused = ''
    fitted = fit_candidates(points)
    n_probe = len(points) - len(fitted)
    failed = failed_points(fitted, fp)
    lines = ['# Forced vibration identification', '']
    if note:
        lines += [f'**{note}**', '']
    amplitude = 'amplitudes ranged from a probe' if params.ranging.enabled else \
        f'amplitude {params.amplitude_nm:g} N*m'
    probes = f' ({n_probe} of the probe, not fitted)' if n_probe else ''
    lines += [f'{len(points)} point(s){probes}, {params.excitation} excitation, '
              f'{params.f_min_hz:g}-{params.f_max_hz:g} Hz, {amplitude}.', '']
    lines += [line for text in stages for line in (text, '')]
    bad = {id(p) for p, _ in failed}
    good = [p for p in fitted if id(p) not in bad]
    over = fp.overparameterised(len(good)) if good else ''
    if failed and 2 * len(failed) >= len(fitted):
        shown = '; '.join(f'{p.f_hz:.4g} Hz ({why})' for p, why in failed[:4])
        more = f'; and {len(failed) - 4} more' if len(failed) > 4 else ''
        refused = (f'{len(failed)} of {len(fitted)} point(s) below the quality thresholds '
                   f'(coherence >= {fp.min_coherence:g}, SNR >= {fp.min_snr_db:g} dB): '
                   f'{shown}{more}')
    try:
        if not fitted:
            raise ModelError('no points' + (' but the probe\'s' if n_probe else ''))
        if not good:
            raise ModelError(refused)
        if over and not fp.allow_overparameterised:
            raise ModelError(f'over-parameterised: {over}; fit.allow_overparameterised to '
                             'fit anyway (his_fvi_analyze --allow-overparameterised)')
        fit = fit_points(good, fp)
    except HisControlError as exc:
        refused = refused or str(exc)
    if fit is not None and failed and not refused:
        lines += [f'{len(failed)} of {len(fitted)} point(s) below the quality thresholds '
                  'left out of the fit (listed below).', '']
    if fit is not None and not refused and not fit.tf.is_stable() and not fp.allow_unstable:
        rhp = [p for p in fit.tf.poles() if p.real >= 0.0]
        refused = (f'the fit is unstable: {len(rhp)} pole(s) with Re >= 0 (' + ', '.join(
            f'{z.real:.4g}{z.imag:+.4g}j' for z in rhp[:4]) + '); fit.allow_unstable to '
            'write it anyway (his_fvi_analyze --allow-unstable)')
    res = resonance(fit) if fit is not None else None
    if fit is not None:
        ranged = {'ranged_amplitude_nm': [float(min(p.input_amplitude for p in good)),
                                          float(max(p.input_amplitude for p in good))]} \
            if params.ranging.enabled else {}
        shown_model = fit.to_model(*units, data_units=SI, extra={
            'source': 'fvi_sweep', 'excitation': params.excitation,
            'band_hz': [params.f_min_hz, params.f_max_hz], 'amplitude_nm': params.amplitude_nm,
            **ranged, **resonance_extra(res)})
        if refused:
            lines += [f'**Model refused, no model.yaml written: {refused}**', '',
                      f'The fit, for information ({units[1]} per {units[0]}):', '']
        else:
            model = shown_model
            lines += [f'Model ({units[1]} per {units[0]}):', '']
            if over:
                lines += [f'Over-parameterised, written as asked: {over}.', '']
            if not fit.tf.is_stable():
                lines += ['Unstable, written as asked (fit.allow_unstable).', '']
        lines += [f'    G(s) = ({_fmt_poly(shown_model.tf.num)}) / '
                  f'({_fmt_poly(shown_model.tf.den)})', '',
                  f'rms relative complex error {100 * fit.rms_rel_error:.3f} %, max '
                  f'{100 * fit.max_rel_error:.3f} %, reduced chi-square '
                  f'{fit.chi2_reduced:.3g}', '',
                  '| pole (rad/s) | natural frequency (Hz) | damping |', '|---|---|---|']
        lines += [f'| {p.pole.real:.4f} {p.pole.imag:+.4f}j | {p.natural_frequency_hz:.4f} | '
                  f'{p.damping:.4f} |' for p in fit.poles()]
        lines.append('')
        lines += resonance_lines(fit, res, good)
        if reference is not None and model is not None:
            errors = coefficient_errors(model, reference)
            if errors is not None:
                lines += [f'Against the reference ({reference.output_unit} per '
                          f'{reference.input_unit}): ' + ', '.join(
                              f'{k} {v:+.3f} %' for k, v in errors.items()), '']
    elif refused:
        lines += [f'**Model refused, no model.yaml written: {refused}**', '']
    if failed:
        lines += [f'Points below the quality thresholds (coherence >= {fp.min_coherence:g}, '
                  f'SNR >= {fp.min_snr_db:g} dB):', '',
                  '| f (Hz) | coherence | SNR (dB) | why |', '|---|---|---|---|']
        lines += [f'| {p.f_hz:.6g} | {p.coherence:.4f} | {p.snr_db:.1f} | {why} |'
                  for p, why in failed]
        lines.append('')
    if points:
        lines += points_table(points, failed, units)
    return Analysis(fit, model, errors, refused, failed, '\n'.join(lines) + '\n', res)


def write_results(folder: str | Path, points: Sequence[FrfPoint], params: FviParams,
                  reference: PlantModel | None = None, session: FviSession | None = None,
                  note: str = '', node_only: Mapping[str, Any] | None = None) -> Results:
    """Write the run folder (module doc) into a new folder; nothing measured is lost.

    ``folder`` must not hold anything yet (:func:`make_output_dir`: results are never
    overwritten). The points, parameters, raw series (``session``), plot and report are
    always written; model.yaml only when :func:`analyse_points` does not refuse the model
    (``Results.refused`` says why, and the report). ``note`` (an abort reason, say) goes to
    the report. ``node_only``: the node's own parameters read from a run's file
    (:data:`NODE_ONLY`), written to params.yaml after ``params``.
    """
    stages = session.planner.summary if session is not None else ()
    analysis = analyse_points(points, params, reference, note, stages)
    out = make_output_dir(folder)
    files = {'points': out / 'points.csv', 'params': out / 'params.yaml'}
    write_points_csv(files['points'], points)
    files['params'].write_text(_params_yaml(params, node_only))
    if session is not None:
        files['raw'] = out / 'raw.npz'
        save_raw(files['raw'], session, _params_yaml(params, node_only))
    model = analysis.model
    fit = analysis.fit
    if model is not None and fit is not None:
        files['model'] = out / 'model.yaml'
        dump_model(model, files['model'], description=(
            f'identified by FVI ({params.excitation}, {len(points)} points), orders '
            f'{params.fit.num_order}/{params.fit.den_order}'))
    if points:
        files['bode'] = out / 'bode.png'
        bode_plot(files['bode'], points, model, reference, UNITS[params.model_units])
    files['report'] = out / 'report.md'
    files['report'].write_text(analysis.report)
    return Results(out, fit, model, analysis.errors, files, analysis.refused, analysis.failed,
                   analysis.resonance)


# --- command line ----------------------------------------------------------------------------

def _load_params(path: Path | None) -> tuple[FviParams, dict[str, Any]]:
    """The identification's parameters of a parameter file, and the node's own
    (:data:`NODE_ONLY`, as they are); any other name is refused."""
    if path is None or not path.exists():
        return FviParams(), {}
    values = load_node_yaml(
        path, NODE, lambda line: print(f'his_fvi_analyze: warning: {line}', file=sys.stderr))
    node_only = {k: v for k, v in values.items() if k in NODE_ONLY}
    return from_flat(FviParams, {k: v for k, v in values.items()
                                 if k not in node_only}), node_only


def main(argv: list[str] | None = None) -> int:
    """Redo the fit of a saved sweep; write model, plot and report. Returns the exit code."""
    ap = argparse.ArgumentParser(prog='his_fvi_analyze', description=__doc__.split('\n')[0])
    ap.add_argument('source', type=Path, help='a run folder, or a points.csv file')
    ap.add_argument('--raw', type=Path, default=None,
                    help='re-estimate the points from this raw.npz (a folder: its raw.npz '
                    'with --from-raw)')
    ap.add_argument('--from-raw', action='store_true',
                    help="use the run folder's raw.npz instead of points.csv")
    ap.add_argument('--params', type=Path, default=None,
                    help="parameter file (default: the run folder's params.yaml)")
    ap.add_argument('--num-order', type=int, default=None)
    ap.add_argument('--den-order', type=int, default=None)
    ap.add_argument('--error', choices=('complex', 'log'), default=None)
    ap.add_argument('--weighting', choices=('uncertainty', 'relative', 'none'), default=None)
    ap.add_argument('--units', choices=tuple(UNITS), default=None,
                    help='model file units: si (rad per N*m) or paper (deg per kN*m)')
    ap.add_argument('--reference', default=None, help='reference model file to compare')
    ap.add_argument('--min-coherence', type=float, default=None,
                    help='refuse the model if a point has less coherence (default: the '
                    "run's fit.min_coherence)")
    ap.add_argument('--min-snr-db', type=float, default=None,
                    help='refuse the model if a point has less signal-to-noise (dB)')
    ap.add_argument('--allow-unstable', action='store_true',
                    help='write the model even if the fit is unstable')
    ap.add_argument('--allow-overparameterised', action='store_true',
                    help='write the model even with more coefficients than the points check')
    ap.add_argument('--out', type=Path, default=None,
                    help='a new output folder (default: <source folder>/analysis, or the '
                    'first free analysis_N beside it); never one that holds anything')
    args = ap.parse_args(argv)
    folder = args.source if args.source.is_dir() else args.source.parent
    out: Path | None = None
    try:
        out = plan_output_dir(args.out or folder / 'analysis', default=args.out is None)
        base, node_only = _load_params(args.params or folder / 'params.yaml')
        overrides: dict[str, Any] = {}
        for key, value in (('fit.num_order', args.num_order), ('fit.den_order', args.den_order),
                           ('fit.error', args.error), ('fit.weighting', args.weighting),
                           ('fit.min_coherence', args.min_coherence),
                           ('fit.min_snr_db', args.min_snr_db),
                           ('fit.allow_unstable', args.allow_unstable or None),
                           ('fit.allow_overparameterised', args.allow_overparameterised or None),
                           ('model_units', args.units)):
            if value is not None:
                overrides[key] = value
        if args.reference is not None:
            overrides['reference_model'] = args.reference
        params = from_flat(FviParams, overrides, base=base)
        raw_path = args.raw or (folder / 'raw.npz' if args.from_raw else None)
        if raw_path is not None:
            points = points_from_raw(load_raw(raw_path))
        else:
            csv_path = args.source if args.source.is_file() else folder / 'points.csv'
            points = read_points_csv(csv_path)
        reference = None
        if params.reference_model:
            reference = load_model(config_path(params.reference_model))
        # Judged before anything is written: a refused model writes no folder (the run's
        # own points and report are where they were).
        refused = analyse_points(points, params, reference).refused
        if refused:
            raise ModelError(f'model refused: {refused}')
        res = write_results(out, points, params, reference, node_only=node_only)
    except HisControlError as exc:
        print(f'his_fvi_analyze: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:   # the output folder vanished or filled up while writing
        print(f'his_fvi_analyze: cannot write {out}: {exc.strerror}', file=sys.stderr)
        return 2
    print(res.files['report'].read_text())
    print('written: ' + ', '.join(str(p) for p in res.files.values()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
