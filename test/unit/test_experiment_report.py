"""The main job's report figures (issue 16): the drop figure shows the estimate and the command
on their own axes and leaves NaN samples as gaps; the closed-loop Bode has a phase axis."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import pyplot as plt

from his_control.analysis.experiment_report import (ClosedLoopCurves, DropRun, Identification,
                                                    aligned_phase_deg, closed_loop_bode,
                                                    closed_loop_section, phase_deg,
                                                    traces_figure)
from his_control.analysis.fvi_report import read_points_csv, write_points_csv
from his_control.analysis.lqr_design import TO_PAPER, design_both
from his_control.core import paper
from his_control.core.closed_loop import DropTrace
from his_control.core.estimation import RollEstimatorParams
from his_control.core.fvi.phasors import FrfPoint
from his_control.core.lqr import LqrDesignParams
from his_control.core.model_io import PlantModel, dump_model, load_model


def _trace(label: str, scale: float) -> DropTrace:
    t = np.arange(1, 801) * 0.005
    roll = scale * 0.08 * np.exp(-0.77 * t) * np.sin(13.27 * t)
    est = roll + 1e-4
    est[:5] = math.nan                          # not valid yet
    cmd = -300.0 * roll if label != 'passive' else np.zeros_like(t)
    p = 2e5 + 5e5 * roll
    p[-1] = math.nan                            # the last pressure sample was not received
    p[400] = math.nan
    return DropTrace(label, t, roll, est, cmd, 0.002 * np.tanh(t) * (label != 'passive'),
                     0.95 * cmd, p, math.nan)


def _line(ax: Any, label: str) -> tuple[np.ndarray, np.ndarray]:
    lines = [ln for ln in ax.get_lines() if ln.get_label() == label]
    assert len(lines) == 1, [ln.get_label() for ln in ax.get_lines()]
    return (np.asarray(lines[0].get_xdata(), dtype=float),
            np.asarray(lines[0].get_ydata(), dtype=float))


def test_the_drop_figure_shows_estimate_command_piston_pressure_on_their_axes() -> None:
    runs = [DropRun('step', _trace('passive', 1.0)), DropRun('step', _trace('moderate', 0.7))]
    fig = traces_figure('step', runs)
    try:
        axes = fig.get_axes()
        assert [ax.get_ylabel() for ax in axes] == [
            'roll (deg)', 'motor speed (rad/s)', 'piston travel (mm)',
            'max circuit pressure (kPa)']
        assert axes[-1].get_xlabel() == 'time from the drop (s)'
        assert all(ax.get_shared_x_axes().joined(axes[0], ax) for ax in axes)
        for run in runs:
            tr, name = run.trace, run.trace.label
            x, y = _line(axes[0], f'{name}: true')
            np.testing.assert_array_equal(x, tr.t_s)
            np.testing.assert_allclose(y, np.degrees(tr.roll_rad))
            _, y = _line(axes[0], f'{name}: estimate')
            np.testing.assert_allclose(y, np.degrees(tr.roll_estimate_rad))
            assert np.isnan(y[:5]).all() and np.isfinite(y[5:]).all()
            _, y = _line(axes[1], f'{name}: command')
            np.testing.assert_array_equal(y, tr.command_rad_s)
            _, y = _line(axes[1], f'{name}: speed')
            np.testing.assert_array_equal(y, tr.motor_speed_rad_s)
            _, y = _line(axes[2], f'{name}: piston')
            np.testing.assert_allclose(y, 1e3 * tr.piston_m)
            # NaN stays NaN (a gap), not the maximum (the jump at the last sample)
            _, y = _line(axes[3], f'{name}: pressure')
            assert math.isnan(y[-1]) and math.isnan(y[400])
            np.testing.assert_allclose(y[:-1][np.isfinite(y[:-1])],
                                       tr.p_max_pa[np.isfinite(tr.p_max_pa)] / 1e3)
        assert len(axes[1].get_lines()) == 4, 'speed and command of each run, nothing else'
    finally:
        plt.close(fig)


def test_aligned_phase_moves_points_by_whole_turns_onto_the_curve() -> None:
    f = np.array([0.5, 2.0, 5.0])
    h = paper.T_AGGRESSIVE.freqresp(2 * np.pi * f)
    got = aligned_phase_deg(h, f, paper.T_AGGRESSIVE)
    grid = np.logspace(-1, 1, 2000)
    ref = np.interp(f, grid, phase_deg(paper.T_AGGRESSIVE.freqresp(2 * np.pi * grid)))
    np.testing.assert_allclose(got, ref, atol=0.5)
    assert np.allclose(np.remainder(got - np.degrees(np.angle(h)) + 1e-9, 360.0), 0, atol=1e-6)


def _closed_loops(tmp_path: Path) -> tuple[PlantModel, list[Any], Identification]:
    model = PlantModel(paper.T0, 'kN*m', 'deg')
    results = design_both(model, LqrDesignParams(), RollEstimatorParams(), 200.0)
    ident = Identification(open_loop=tmp_path, model=model)
    f = np.logspace(math.log10(0.2), 1, 12)
    for r in results:
        folder = tmp_path / r.preset
        folder.mkdir()
        si = r.closed_loop.scaled(1.0 / TO_PAPER)
        g = si.freqresp(2 * np.pi * f) * (1.0 + 0.01 * np.cos(7 * f))
        write_points_csv(folder / 'points.csv', [
            FrfPoint(float(fk), complex(gk), 1e-6, 0.99, 5.0, float(abs(gk)) * 5, 2, 400)
            for fk, gk in zip(f, g)])
        dump_model(PlantModel.from_si(si), folder / 'model.yaml')
        ident.closed_loop[r.preset] = folder
    return model, results, ident


def test_the_closed_loop_bode_has_a_phase_axis_for_points_and_curves(tmp_path: Path) -> None:
    model, results, ident = _closed_loops(tmp_path)
    tf = model.si().scaled(TO_PAPER)
    out = tmp_path / 'report'
    out.mkdir()
    lines = closed_loop_section(out, tf, results, ident, {})
    png = out / 'closed_loop_bode.png'
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert any(line.startswith('| moderate |') for line in lines)
    curves = []
    for r in results:
        pts = read_points_csv(ident.closed_loop[r.preset] / 'points.csv')
        curves.append(ClosedLoopCurves(
            r.preset, np.array([q.f_hz for q in pts]),
            np.array([q.g for q in pts]) * TO_PAPER,
            load_model(ident.closed_loop[r.preset] / 'model.yaml').si().scaled(TO_PAPER),
            r.closed_loop, paper.T_MODERATE if r.preset == 'moderate' else paper.T_AGGRESSIVE,
            'T_m' if r.preset == 'moderate' else 'T_a'))
    fig = closed_loop_bode(tf, curves)
    try:
        ax_m, ax_p = fig.get_axes()
        assert ax_m.get_ylabel() == 'magnitude (dB, deg per kN*m)'
        assert ax_p.get_ylabel() == 'phase (deg)' and ax_p.get_xlabel() == 'frequency (Hz)'
        assert ax_p.get_shared_x_axes().joined(ax_m, ax_p) and ax_p.get_xscale() == 'log'
        labels = [ln.get_label() for ln in ax_m.get_lines()]
        assert labels == [ln.get_label() for ln in ax_p.get_lines()], 'each curve in both'
        for c in curves:
            x, y = _line(ax_p, f'{c.preset}: FVI points')
            np.testing.assert_array_equal(x, c.f_hz)
            wrapped = np.remainder(y - np.degrees(np.angle(c.points)) + 180.0, 360.0) - 180.0
            np.testing.assert_allclose(wrapped, 0.0, atol=1e-9)
            xf, yf = _line(ax_p, f'{c.preset}: fitted to the points')
            assert np.max(np.abs(y - np.interp(x, xf, yf))) < 10.0, 'on the fitted curve'
            xp, yp = _line(ax_p, f'{c.preset}: predicted LQG')
            np.testing.assert_allclose(yp, phase_deg(c.predicted.freqresp(2 * np.pi * xp)))
            _line(ax_p, f'paper {c.paper_name}')
            _, mag = _line(ax_m, f'{c.preset}: FVI points')
            np.testing.assert_allclose(mag, 20 * np.log10(np.abs(c.points)))
        _line(ax_p, 'open loop, identified')
    finally:
        plt.close(fig)
