"""The experiment's report: this run's drop-test numbers beside the paper's, and the figures.

Every number is computed here from the traces of this run; the paper's figures come from
:mod:`his_control.core.paper` and stand beside them for comparison only.
Settling times within one drop mode share one band: 2 % of the passive run's event size
(its larger of |initial - final| and largest excursion), so "settles faster" compares like
with like.
"""
from __future__ import annotations

import csv
import json
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from his_control import __version__
from his_control.analysis.fvi_report import read_points_csv
from his_control.analysis.lqr_design import TO_PAPER, PresetResult, design_both, peak, plots
from his_control.core import paper
from his_control.core.closed_loop import DropResult, DropTrace, drop_result
from his_control.core.estimation import RollEstimatorParams
from his_control.core.lqr import LqrDesignParams
from his_control.core.lti import FloatArray, TransferFunction, observability_form, simulate
from his_control.core.model_io import PlantModel, load_model
from his_control.core.params import flat_fields, from_flat
from his_control.core.rig_description import load_node_config
from his_control.resources import config_path
from his_control.analysis.plotting import pyplot

MODE_TITLES = {'step': 'step of roll moment (sized for the paper\'s 4.56 deg passive peak)',
               'release': 'release from a held roll angle (the crane lets go)'}


@dataclass
class Identification:
    """The FVI results of a run: result folders and the identified open-loop model."""

    open_loop: Path | None = None
    model: PlantModel | None = None
    closed_loop: dict[str, Path] = field(default_factory=dict)
    #: The parameters the controller and the estimator ran with (node -> flat names, e.g.
    #: from a recording); a node not here is read from its config file.
    node_params: dict[str, dict[str, Any]] = field(default_factory=dict)

    def params_of(self, node: str) -> dict[str, Any]:
        """``node``'s parameters: as recorded, else its config file's."""
        found = self.node_params.get(node)
        if found:
            return dict(found)
        return load_node_config(config_path(f'{node}.yaml'), node)


@dataclass(frozen=True)
class DropRun:
    """One recorded drop test: its mode ('step' or 'release') and its trace."""

    mode: str
    trace: DropTrace


def results_by_mode(runs: list[DropRun]) -> dict[str, list[DropResult]]:
    """Drop results per mode, settling measured in the passive run's band."""
    out: dict[str, list[DropResult]] = {}
    for mode in dict.fromkeys(r.mode for r in runs):
        group = [r for r in runs if r.mode == mode]
        passive = next((r for r in group if r.trace.label == 'passive'), group[0])
        band = drop_result(passive.trace, mode).metrics.band
        out[mode] = [drop_result(r.trace, mode, band_abs_deg=band) for r in group]
    return out


def _pct(x: float, ref: float) -> str:
    return f'{100.0 * (x / ref - 1.0):+.1f} %' if ref else 'n/a'


def table(mode: str, results: list[DropResult]) -> list[str]:
    """Markdown rows for one drop mode."""
    passive = next((r for r in results if r.label == 'passive'), results[0])
    lines = [f'### Drop test: {MODE_TITLES.get(mode, mode)}', '',
             '| run | peak roll (deg) | paper | vs passive | paper | 2 % settling (s) | paper '
             '| final (deg) | travel (mm) | motor speed (rad/s) | peak pressure (kPa) | vs '
             'passive | estimate rms error (deg) |',
             '|' + '---|' * 13]
    for r in results:
        m = r.metrics
        p_paper = paper.DROP_PEAK_DEG.get(r.label, math.nan)
        settle = f'{m.settling_time_s:.2f}' if m.settling_time_s is not None else \
            'not settled'
        s_paper = paper.SETTLING_S['passive' if r.label == 'passive' else 'active']
        vs_paper = _pct(p_paper, paper.DROP_PEAK_DEG['passive']) if r.label != 'passive' \
            else '-'
        lines.append(
            f'| {r.label} | {m.peak:.3f} | {p_paper:.2f} | '
            f'{_pct(m.peak, passive.metrics.peak) if r is not passive else "-"} | {vs_paper} | '
            f'{settle} | {s_paper:.0f} | {m.final:.3f} | {1e3 * r.max_travel_m:.1f} | '
            f'{r.max_speed_rad_s:.0f} | {r.peak_pressure_pa / 1e3:.1f} | '
            f'{_pct(r.peak_pressure_pa, passive.peak_pressure_pa) if r is not passive else "-"}'
            f' | {math.degrees(r.estimate_rms_error_rad):.4f} |')
    lines.append('')
    return lines


#: The drop figure's axes, top to bottom: (y label, [(trace field, scale, what, style)]).
#: Lines of one run share its colour; NaN samples (an estimate not valid, a pressure not
#: received) are drawn as gaps.
TRACE_AXES = (
    ('roll (deg)', [('roll_rad', 180.0 / math.pi, 'true', '-'),
                    ('roll_estimate_rad', 180.0 / math.pi, 'estimate', '--')]),
    ('motor speed (rad/s)', [('motor_speed_rad_s', 1.0, 'speed', '-'),
                             ('command_rad_s', 1.0, 'command', '--')]),
    ('piston travel (mm)', [('piston_m', 1e3, 'piston', '-')]),
    ('max circuit pressure (kPa)', [('p_max_pa', 1e-3, 'pressure', '-')]),
)
RUN_COLORS = {'passive': 'k', 'moderate': 'tab:blue', 'aggressive': 'tab:red'}


def traces_figure(mode: str, runs: list[DropRun]) -> Any:
    """The drop figure of one mode (a matplotlib Figure; the caller closes it): true and
    estimated roll (deg), motor speed and its command (rad/s), piston travel (mm) and the
    larger circuit pressure (kPa) of each run, on axes sharing the time from the drop (the
    paper's figures 11-13). Samples that are NaN stay NaN: gaps, never filled."""
    plt = pyplot()
    fig, axes = plt.subplots(len(TRACE_AXES), 1, figsize=(8, 10), sharex=True)
    for run in runs:
        tr = run.trace
        c = RUN_COLORS.get(tr.label, None)
        for ax, (_, lines) in zip(axes, TRACE_AXES):
            for name, scale, what, style in lines:
                y = np.asarray(getattr(tr, name), dtype=float) * scale
                ax.plot(tr.t_s, y, color=c, ls=style, lw=1.0, label=f'{tr.label}: {what}')
    for ax, (ylabel, _) in zip(axes, TRACE_AXES):
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc='upper right', ncol=max(1, len(runs)))
    axes[-1].set_xlabel('time from the drop (s)')
    axes[0].set_title(f'Drop test, {mode}: {MODE_TITLES.get(mode, mode)}', fontsize=10)
    fig.tight_layout()
    return fig


def plot_traces(out: Path, mode: str, runs: list[DropRun]) -> Path:
    """``drop_<mode>.png``: :func:`traces_figure`."""
    plt = pyplot()
    fig = traces_figure(mode, runs)
    path = out / f'drop_{mode}.png'
    try:
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)
    return path


def write_traces(out: Path, run: DropRun) -> Path:
    """One CSV per run: time, true and estimated roll, command, piston, pressure."""
    tr = run.trace
    path = out / f'drop_{run.mode}_{tr.label}.csv'
    with open(path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['t_s', 'roll_rad', 'roll_estimate_rad', 'command_rad_s', 'piston_m',
                    'motor_speed_rad_s', 'p_max_pa'])
        for row in zip(tr.t_s, tr.roll_rad, tr.roll_estimate_rad, tr.command_rad_s,
                       tr.piston_m, tr.motor_speed_rad_s, tr.p_max_pa):
            w.writerow([f'{v:.9g}' for v in row])
    return path


def _diff(x: float, ref: float) -> str:
    return f'{100.0 * (x - ref) / abs(ref):+.2f} %' if ref else 'n/a'


def _coefficients(tf: TransferFunction) -> dict[str, float]:
    """b1, b0, a1, a0 of a 1-zero 2-pole model (num padded)."""
    num = (0.0,) * (2 - len(tf.num)) + tf.num
    return {'b1': num[-2], 'b0': num[-1], 'a1': tf.den[-2], 'a0': tf.den[-1]}


def _mode(tf: TransferFunction) -> tuple[float, float]:
    """Frequency (Hz) and damping of the lightest-damped pole pair."""
    p = [z for z in tf.poles() if z.imag > 0]
    if not p:
        return math.nan, math.nan
    z = min(p, key=lambda q: -q.real / abs(q))
    return abs(z) / (2 * math.pi), -z.real / abs(z)


def identification_section(out: Path, ident: Identification) -> tuple[list[str], dict]:
    """Tables and figures of the identification and design stages; lines and numbers."""
    if ident.model is None or ident.open_loop is None:
        return [], {}
    model = ident.model
    tf = model.si().scaled(TO_PAPER)
    numbers: dict[str, object] = {}
    lines = ['## Open loop identified by FVI (roll moment -> roll angle, deg per kN*m)', '',
             '| coefficient | this run | paper T0 (eq. 6) | difference |', '|---|---|---|---|']
    ours, ref = _coefficients(tf), _coefficients(paper.T0)
    for k in ('b1', 'b0', 'a1', 'a0'):
        lines.append(f'| {k} | {ours[k]:.5g} | {ref[k]:.5g} | {_diff(ours[k], ref[k])} |')
    f0, z0 = _mode(tf)
    fr, zr = _mode(paper.T0)
    p0, fp0 = peak(tf)
    pr0, fpr0 = peak(paper.T0)
    lines += [f'| resonance (Hz) | {f0:.4f} | {fr:.4f} | {_diff(f0, fr)} |',
              f'| damping | {z0:.4f} | {zr:.4f} | {_diff(z0, zr)} |',
              f'| peak (dB) | {20 * math.log10(p0):.2f} at {fp0:.2f} Hz | '
              f'{20 * math.log10(pr0):.2f} at {fpr0:.2f} Hz | '
              f'{20 * math.log10(p0) - 20 * math.log10(pr0):+.2f} dB |', '',
              f'Fit error {100 * float(model.extra.get("fit_rms_rel_error", math.nan)):.2f} % '
              'rms (relative, complex). The paper\'s "about 2.3 Hz" is its closed-loop '
              'figure; T0\'s own poles are at 2.11 Hz.', '']
    numbers['identified'] = {'num': list(tf.num), 'den': list(tf.den), 'resonance_hz': f0,
                             'damping': z0}
    shutil.copy(ident.open_loop / 'bode.png', out / 'fvi_open_loop.png')
    lines += ['![open-loop Bode: FVI points, fit, paper T0](fvi_open_loop.png)', '']
    ctrl = ident.params_of('lqr_controller')
    design = from_flat(LqrDesignParams, {k[len('design.'):]: v for k, v in ctrl.items()
                                         if k.startswith('design.')})
    known = flat_fields(RollEstimatorParams)
    est = from_flat(RollEstimatorParams, {k: v for k, v in ident.params_of(
        'roll_estimator').items() if k in known})
    results = design_both(model, design, est, 200.0)
    lines += ['## LQR designed from the identified model', '',
              '| preset | gains K (paper units) | paper eq. 8 / 10 | LQG closed-loop poles '
              '(rad/s) |', '|---|---|---|---|']
    for r in results:
        poles = ', '.join(f'{z.real:.2f}{z.imag:+.2f}j' for z in np.sort_complex(r.loop.poles)
                          if z.imag >= 0)
        lines.append(f'| {r.preset} | {np.round(r.design.K, 2).tolist()} | '
                     f'{list(paper.GAINS[r.preset])} | {poles} (and conjugates) |')
        numbers[f'gains_{r.preset}'] = r.design.K.tolist()
    lines += ['', 'The last gain is sqrt(Q44) in both, as in the paper. The others differ: '
              'the paper\'s come from a design model it does not publish; the signs follow '
              'the rig\'s convention w = d - g x_a.', '']
    figs = plots(model, results, out)
    lines += [f'![{p.stem}]({p.name})' for p in figs] + ['']
    if ident.closed_loop:
        lines += closed_loop_section(out, tf, results, ident, numbers)
    return lines, numbers


@dataclass(frozen=True)
class ClosedLoopCurves:
    """What the closed-loop Bode shows of one preset (deg per kN*m): the FVI points, the model
    fitted to them, the predicted LQG closed loop and the paper's."""

    preset: str
    f_hz: FloatArray
    points: NDArray[np.complex128]
    fitted: TransferFunction
    predicted: TransferFunction
    paper: TransferFunction
    paper_name: str


def phase_deg(h: NDArray[np.complex128]) -> FloatArray:
    """Phase (deg) of a response on an ascending frequency grid, unwrapped along it."""
    return np.degrees(np.unwrap(np.angle(h)))


def aligned_phase_deg(points: NDArray[np.complex128], f_hz: FloatArray,
                      curve: TransferFunction) -> FloatArray:
    """Phase (deg) of measured points, each moved by whole turns to lie within 180 deg of
    ``curve``'s unwrapped phase (:func:`phase_deg` from 0.1 Hz up) at its frequency, so the
    points sit on the curve they were fitted with, not a turn away."""
    f_hz = np.asarray(f_hz, dtype=float)
    lo = min(0.1, float(np.min(f_hz))) if f_hz.size else 0.1
    grid = np.logspace(math.log10(lo), math.log10(max(10.0, float(np.max(f_hz, initial=lo)))),
                       2000)
    ref = np.interp(f_hz, grid, phase_deg(curve.freqresp(2 * np.pi * grid)))
    raw = np.degrees(np.angle(points))
    return raw + 360.0 * np.round((ref - raw) / 360.0)


def closed_loop_bode(tf: TransferFunction, curves: list[ClosedLoopCurves]) -> Any:
    """Magnitude (dB) and, under it on the same frequency axis, phase (deg) of the open loop
    and of each preset's FVI points, fitted model, predicted LQG and the paper's closed loop
    (a matplotlib Figure; the caller closes it)."""
    plt = pyplot()
    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(8, 8), sharex=True)
    f = np.logspace(-1, 1, 600)
    w = 2 * np.pi * f

    def curve(sys_tf: TransferFunction, style: str, color: str, label: str) -> None:
        h = sys_tf.freqresp(w)
        ax_m.semilogx(f, 20 * np.log10(np.abs(h)), style, color=color, label=label)
        ax_p.semilogx(f, phase_deg(h), style, color=color, label=label)

    curve(tf, '-', 'k', 'open loop, identified')
    for c in curves:
        color = 'tab:blue' if c.preset == 'moderate' else 'tab:red'
        label = f'{c.preset}: FVI points'
        ax_m.semilogx(c.f_hz, 20 * np.log10(np.abs(c.points)), 'o', color=color, ms=4,
                      label=label)
        ax_p.semilogx(c.f_hz, aligned_phase_deg(c.points, c.f_hz, c.fitted), 'o',
                      color=color, ms=4, label=label)
        curve(c.fitted, '--', color, f'{c.preset}: fitted to the points')
        curve(c.predicted, '-', color, f'{c.preset}: predicted LQG')
        curve(c.paper, ':', color, f'paper {c.paper_name}')
    ax_m.set_ylabel('magnitude (dB, deg per kN*m)')
    ax_p.set_ylabel('phase (deg)')
    ax_p.set_xlabel('frequency (Hz)')
    for ax in (ax_m, ax_p):
        ax.grid(True, which='both', alpha=0.3)
    ax_m.legend(fontsize=7)
    ax_m.set_title('Closed loop: FVI points, fit, prediction, paper (cf. figures 7-9)',
                   fontsize=10)
    fig.tight_layout()
    return fig


def closed_loop_section(out: Path, tf: TransferFunction, results: list[PresetResult],
                        ident: Identification, numbers: dict) -> list[str]:
    """Measured closed loops beside the prediction and the paper's T_m, T_a."""
    plt = pyplot()
    p0, _ = peak(tf)
    db0 = 20 * math.log10(p0)
    lines = ['## Closed loop identified by FVI (disturbance -> roll, deg per kN*m)', '',
             '| preset | measured peak (dB) at Hz | predicted LQG peak | paper | reduction vs '
             'open loop (% of dB / % of magnitude) | paper (% of dB) |',
             '|---|---|---|---|---|---|']
    curves: list[ClosedLoopCurves] = []
    for r in results:
        folder = ident.closed_loop.get(r.preset)
        if folder is None:
            continue
        pts = read_points_csv(folder / 'points.csv')
        fk = np.array([q.f_hz for q in pts])
        g = np.array([TO_PAPER * q.g for q in pts], dtype=np.complex128)
        measured = load_model(folder / 'model.yaml').si().scaled(TO_PAPER)
        pm, fm = peak(measured)
        pp, fpp = peak(r.closed_loop)
        ref = paper.T_MODERATE if r.preset == 'moderate' else paper.T_AGGRESSIVE
        pr, fr = peak(ref)
        dbm = 20 * math.log10(pm)
        lines.append(f'| {r.preset} | {dbm:.2f} at {fm:.2f} | {20 * math.log10(pp):.2f} at '
                     f'{fpp:.2f} | {20 * math.log10(pr):.2f} at {fr:.2f} | '
                     f'{100 * (db0 - dbm) / db0:.1f} / {100 * (1 - pm / p0):.1f} | '
                     f'{paper.PEAK_REDUCTION_DB_PERCENT[r.preset]} |')
        numbers[f'closed_loop_{r.preset}'] = {'peak_db': dbm, 'peak_hz': fm,
                                              'predicted_peak_db': 20 * math.log10(pp)}
        curves.append(ClosedLoopCurves(r.preset, fk, g, measured, r.closed_loop, ref,
                                       'T_m' if r.preset == 'moderate' else 'T_a'))
    fig = closed_loop_bode(tf, curves)
    try:
        fig.savefig(out / 'closed_loop_bode.png', dpi=110)
    finally:
        plt.close(fig)
    lines += ['', 'Measured peak: of the model fitted to the closed-loop points (1 zero, 4 '
              'poles, as the paper\'s eq. 11-12). Phase: the points are placed within half a '
              'turn of the fitted model\'s phase.', '',
              '![closed-loop Bode](closed_loop_bode.png)', '']
    lines += step_figure(out, tf, results)
    return lines


def step_figure(out: Path, tf: TransferFunction, results: list[PresetResult]) -> list[str]:
    """Unit-step responses of the identified open loop and the predicted closed loops."""
    plt = pyplot()
    dt = 1e-3
    t = np.arange(8001) * dt
    fig, ax = plt.subplots(figsize=(8, 4))
    for label, sys_tf, c in [('open loop, identified', tf, 'k')] + [
            (f'{r.preset} LQG, predicted', r.closed_loop,
             'tab:blue' if r.preset == 'moderate' else 'tab:red') for r in results]:
        y, _ = simulate(observability_form(sys_tf), np.ones_like(t), dt)
        ax.plot(t, y[:, 0], color=c, label=label)
    ax.set_xlabel('time (s)')
    ax.set_ylabel('roll (deg) per kN*m step')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / 'step_responses.png', dpi=110)
    plt.close(fig)
    return ['![step responses](step_responses.png)', '']


def write_report(out: Path, runs: list[DropRun],
                 ident: Identification | None = None, rig: str = 'sim') -> Path:
    """Write README.md, results.json, the CSV traces and the PNG figures; the README path.
    ``rig``: 'sim' or 'hardware' (the title; on the hardware rig the roll is the measured
    one, and the estimate's error is against it)."""
    out.mkdir(parents=True, exist_ok=True)
    by_mode = results_by_mode(runs)
    where = 'simulated rig' if rig == 'sim' else 'hardware rig'
    lines = [f'# his_control: the experiment on the {where} (version {__version__})', '']
    if rig != 'sim':
        lines += ['The roll is the measured one (the LVDTs, `roll/measured`); the estimate\'s '
                  'rms error is against it.', '']
    ident_numbers: dict = {}
    if ident is not None and ident.model is not None:
        section, ident_numbers = identification_section(out, ident)
        lines += section
    for mode, results in by_mode.items():
        lines += table(mode, results)
        group = [r for r in runs if r.mode == mode]
        png = plot_traces(out, mode, group)
        lines += [f'![drop test, {mode}]({png.name})', '']
        for run in group:
            write_traces(out, run)
    peaks = ' / '.join(str(paper.DROP_PEAK_DEG[m])
                       for m in ('passive', 'moderate', 'aggressive'))
    lines += [
        f'Paper: drop-test peaks {peaks} deg (section 5.2), settling '
        f'{paper.SETTLING_S["passive"]:g} s passive, {paper.SETTLING_S["active"]:g} s active, '
        f'maximum pressure +{paper.PRESSURE_INCREASE_PERCENT:g} % active vs passive.',
        'Settling: the time after which the roll stays within the passive run\'s 2 % band '
        '(2 % of its event size) around the final value.', '']
    path = out / 'README.md'
    path.write_text('\n'.join(lines) + '\n')
    doc: dict[str, object] = {mode: [result_dict(r) for r in results]
                              for mode, results in by_mode.items()}
    doc.update(ident_numbers)
    (out / 'results.json').write_text(json.dumps(doc, indent=2))
    return path


def result_dict(r: DropResult) -> dict[str, object]:
    """One drop result as plain numbers (SI, roll in degrees), for results.json."""
    m = r.metrics
    return {'label': r.label, 'peak_roll_deg': m.peak, 'peak_time_s': m.peak_time_s,
            'settling_time_s': m.settling_time_s, 'settling_band_deg': m.band,
            'final_roll_deg': m.final, 'max_travel_m': r.max_travel_m,
            'max_motor_speed_rad_s': r.max_speed_rad_s, 'peak_pressure_pa': r.peak_pressure_pa,
            'estimate_rms_error_rad': r.estimate_rms_error_rad}
