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
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from his_control import __version__
from his_control.core import paper
from his_control.core.closed_loop import DropResult, DropTrace, drop_result

MODE_TITLES = {'step': 'step of roll moment (sized for the paper\'s 4.56 deg passive peak)',
               'release': 'release from a held roll angle (the crane lets go)'}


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


def plot_traces(out: Path, mode: str, runs: list[DropRun]) -> Path:
    """Roll, command and pressure of the runs of one mode (the paper's figures 11-13)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    colors = {'passive': 'k', 'moderate': 'tab:blue', 'aggressive': 'tab:red'}
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for run in runs:
        tr = run.trace
        c = colors.get(tr.label, None)
        axes[0].plot(tr.t_s, np.degrees(tr.roll_rad), color=c, label=tr.label)
        axes[1].plot(tr.t_s, 1e3 * tr.piston_m, color=c, label=tr.label)
        axes[2].plot(tr.t_s, tr.p_max_pa / 1e3, color=c, label=tr.label)
    axes[0].set_ylabel('roll (deg)')
    axes[1].set_ylabel('piston (mm)')
    axes[2].set_ylabel('max circuit pressure (kPa)')
    axes[2].set_xlabel('time from the drop (s)')
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend()
    axes[0].set_title(f'Drop test, {mode}: {MODE_TITLES.get(mode, mode)}', fontsize=10)
    fig.tight_layout()
    path = out / f'drop_{mode}.png'
    fig.savefig(path, dpi=110)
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


def write_report(out: Path, runs: list[DropRun]) -> Path:
    """Write README.md, the CSV traces and the PNG figures into ``out``; the README path."""
    out.mkdir(parents=True, exist_ok=True)
    by_mode = results_by_mode(runs)
    lines = [f'# his_control: the experiment on the simulated rig (version {__version__})', '']
    for mode, results in by_mode.items():
        lines += table(mode, results)
        group = [r for r in runs if r.mode == mode]
        png = plot_traces(out, mode, group)
        lines += [f'![drop test, {mode}]({png.name})', '']
        for run in group:
            write_traces(out, run)
    lines += [
        'Paper: drop-test peaks 4.56 / 3.0 / 2.05 deg (section 5.2), settling 5 s passive, '
        '4 s active, maximum pressure +42.9 % active vs passive.',
        'Settling: the time after which the roll stays within the passive run\'s 2 % band '
        '(2 % of its event size) around the final value.', '']
    path = out / 'README.md'
    path.write_text('\n'.join(lines) + '\n')
    (out / 'results.json').write_text(json.dumps(
        {mode: [result_dict(r) for r in results] for mode, results in by_mode.items()},
        indent=2))
    return path


def result_dict(r: DropResult) -> dict[str, object]:
    """One drop result as plain numbers (SI, roll in degrees), for results.json."""
    m = r.metrics
    return {'label': r.label, 'peak_roll_deg': m.peak, 'peak_time_s': m.peak_time_s,
            'settling_time_s': m.settling_time_s, 'settling_band_deg': m.band,
            'final_roll_deg': m.final, 'max_travel_m': r.max_travel_m,
            'max_motor_speed_rad_s': r.max_speed_rad_s, 'peak_pressure_pa': r.peak_pressure_pa,
            'estimate_rms_error_rad': r.estimate_rms_error_rad}
