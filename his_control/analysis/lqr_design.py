"""``his_lqr_design``: gains, LQG poles and predicted closed loops, with the paper's figures.

Designs both presets from a model file (the paper's T0 by default, or an FVI result), closes
the loop through the Kalman filter configured in ``config/roll_estimator.yaml``, prints the
gains beside eq. 8/10, the closed-loop poles, the predicted disturbance -> roll transfer
functions beside eq. 11/12, the resonance peak reductions, and writes the Bode plot (the
paper's figure 9) and the pole map (figure 10) as PNG files.
"""
from __future__ import annotations

import argparse
import math
import sys
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from his_control.analysis.output_dir import make_output_dir, plan_output_dir
from his_control.core import paper
from his_control.core.errors import HisControlError, ModelError
from his_control.core.estimation import RollEstimatorParams, RollKalmanFilter
from his_control.core.lqr import LqgLoop, LqrDesign, LqrDesignParams, design_lqr, lqg_loop
from his_control.core.lti import TransferFunction
from his_control.core.model_io import PlantModel, load_model
from his_control.core.params import from_flat
from his_control.core.rig_description import load_node_config
from his_control.resources import config_path
from his_control.analysis.plotting import pyplot

TO_PAPER = 180.0 / math.pi * 1000.0       # rad per N*m -> deg per kN*m
PRESETS = ('moderate', 'aggressive')


@dataclass(frozen=True)
class PresetResult:
    """One preset: the design, its LQG loop and the predicted closed loop (deg per kN·m)."""

    preset: str
    design: LqrDesign
    loop: LqgLoop
    closed_loop: TransferFunction


def design_both(model: PlantModel, design_params: LqrDesignParams,
                est_params: RollEstimatorParams, sample_rate_hz: float) -> list[PresetResult]:
    """Design moderate and aggressive and close each through the Kalman filter."""
    plant = model.si()
    kf = RollKalmanFilter(est_params, plant)
    r_c = est_params.measurement_noise_rad ** 2 / sample_rate_hz
    out = []
    for preset in PRESETS:
        p = replace(design_params, preset=preset)
        design = design_lqr(plant, p)
        loop = lqg_loop(design, plant, p, kf.Qc(), r_c, est_params.estimate_disturbance)
        out.append(PresetResult(preset, design, loop,
                                loop.disturbance_to_roll().scaled(TO_PAPER)))
    return out


def peak(tf: TransferFunction) -> tuple[float, float]:
    """Largest |H(j w)| over 0.01-100 Hz, and its frequency (Hz)."""
    f = np.logspace(-2, 2, 40000)
    mag = np.abs(tf.freqresp(2 * np.pi * f))
    k = int(np.argmax(mag))
    return float(mag[k]), float(f[k])


def _fmt_tf(tf: TransferFunction) -> str:
    def poly(c: tuple[float, ...]) -> str:
        n = len(c) - 1
        terms = []
        for i, v in enumerate(c):
            power = n - i
            s = '' if power == 0 else ('s' if power == 1 else f's^{power}')
            terms.append(f'{v:.4g}{" " + s if s else ""}')
        return ' + '.join(terms).replace('+ -', '- ')
    return f'({poly(tf.num)}) / ({poly(tf.den)})'


def report(model: PlantModel, results: list[PresetResult]) -> str:
    """The printed table: gains, poles, predicted closed loops, peak reductions."""
    t0 = model.si().scaled(TO_PAPER)
    p0, f0 = peak(t0)
    lines = [f'model: {_fmt_tf(t0)} deg/(kN*m); open-loop peak {p0:.1f} '
             f'({20 * math.log10(p0):.2f} dB) at {f0:.3f} Hz', '']
    for r in results:
        d = r.design
        lines.append(f'## {r.preset}: Q = diag({", ".join(f"{q:g}" for q in np.diag(d.Q))}), '
                     f'R = {d.R:g}, states {list(d.model.state_names)} in {d.model.units} units')
        lines.append(f'  gains K      = {np.round(d.K, 2).tolist()}')
        lines.append(f'  paper eq.    = {list(paper.GAINS[r.preset])}  (|K4| = sqrt(Q44) = '
                     f'{math.sqrt(d.Q[-1, -1]):.2f} both)')
        lines.append(f'  gains K (SI) = {np.round(d.K_si, 3).tolist()}  '
                     '(u rad/s per [m, rad, rad, rad*s])')
        lines.append(f'  LQR poles    = {_poles(d.poles)}')
        lines.append(f'  LQG poles    = {_poles(r.loop.poles)}')
        cl = r.closed_loop
        pk, fk = peak(cl)
        ref = paper.T_MODERATE if r.preset == 'moderate' else paper.T_AGGRESSIVE
        pr, fr = peak(ref)
        db0, db, dbr = 20 * math.log10(p0), 20 * math.log10(pk), 20 * math.log10(pr)
        lines.append(f'  predicted T  = {_fmt_tf(cl)}')
        lines.append(f'  paper T      = {_fmt_tf(ref)}')
        lines.append(f'  peak {pk:.1f} ({db:.2f} dB) at {fk:.2f} Hz; paper {pr:.1f} '
                     f'({dbr:.2f} dB) at {fr:.2f} Hz')
        lines.append(f'  peak reduction vs open loop: {100 * (db0 - db) / db0:.1f} % of dB, '
                     f'{100 * (1 - pk / p0):.1f} % of magnitude (paper '
                     f'{paper.PEAK_REDUCTION_DB_PERCENT[r.preset]} % of dB)')
        lines.append('')
    return '\n'.join(lines)


def _poles(p: np.ndarray) -> str:
    p = np.sort_complex(p)
    return ', '.join(f'{z.real:.2f}{z.imag:+.2f}j' if abs(z.imag) > 1e-9 else f'{z.real:.2f}'
                     for z in p)


def plots(model: PlantModel, results: list[PresetResult], out: Path) -> list[Path]:
    """Bode (figure 9) and pole map (figure 10) PNGs."""
    plt = pyplot()
    out.mkdir(parents=True, exist_ok=True)
    f = np.logspace(-1, 1, 800)
    w = 2 * np.pi * f
    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    curves = [('open loop (model)', model.si().scaled(TO_PAPER), 'k', '-')]
    for r in results:
        curves.append((f'{r.preset} LQG, predicted', r.closed_loop,
                       'tab:blue' if r.preset == 'moderate' else 'tab:red', '-'))
    curves += [('paper T0 (eq. 6)', paper.T0, 'k', ':'),
               ('paper T_m (eq. 11)', paper.T_MODERATE, 'tab:blue', ':'),
               ('paper T_a (eq. 12)', paper.T_AGGRESSIVE, 'tab:red', ':')]
    for label, tf, color, style in curves:
        h = tf.freqresp(w)
        ax_m.semilogx(f, 20 * np.log10(np.abs(h)), color=color, ls=style, label=label)
        ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(h))), color=color, ls=style)
    ax_m.set_ylabel('magnitude (dB, deg per kN*m)')
    ax_p.set_ylabel('phase (deg)')
    ax_p.set_xlabel('frequency (Hz)')
    ax_m.legend(fontsize=8)
    ax_m.grid(True, which='both', alpha=0.3)
    ax_p.grid(True, which='both', alpha=0.3)
    fig.suptitle('Disturbance -> roll: open loop and LQG closed loops (cf. paper figure 9)')
    bode = out / 'lqr_bode.png'
    fig.tight_layout()
    fig.savefig(bode, dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 6))
    p0 = model.si().poles()
    ax.plot(p0.real, p0.imag, 'kx', ms=9, label='open loop')
    for r in results:
        c = 'tab:blue' if r.preset == 'moderate' else 'tab:red'
        ax.plot(r.design.poles.real, r.design.poles.imag, 'o', mfc='none', color=c,
                label=f'{r.preset} LQR')
        ax.plot(r.loop.poles.real, r.loop.poles.imag, '.', color=c, label=f'{r.preset} LQG')
    ax.axvline(0, color='k', lw=0.5)
    ax.set_xlabel('real (rad/s)')
    ax.set_ylabel('imaginary (rad/s)')
    ax.set_xscale('symlog', linthresh=10)
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    ax.set_title('Closed-loop poles (cf. paper figure 10)')
    poles = out / 'lqr_poles.png'
    fig.tight_layout()
    fig.savefig(poles, dpi=110)
    plt.close(fig)
    return [bode, poles]


def _warn(line: str) -> None:
    print(f'his_lqr_design: warning: {line}', file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit code."""
    parser = argparse.ArgumentParser(prog='his_lqr_design', description=__doc__.split('\n')[0])
    parser.add_argument('--model', default=None, help='model file (default: the controller '
                        'config\'s model_file)')
    parser.add_argument('--controller-config', default='lqr_controller.yaml')
    parser.add_argument('--estimator-config', default='roll_estimator.yaml')
    parser.add_argument('--sample-rate', type=float, default=200.0,
                        help='measurement rate, Hz (the rig publish rate)')
    parser.add_argument('--out', type=Path, default=None,
                        help='a new folder for the figures (default report/design, or the '
                        'first free report/design_N); never one that holds anything')
    args = parser.parse_args(argv)
    if not (math.isfinite(args.sample_rate) and args.sample_rate > 0):
        parser.error('--sample-rate must be a positive number of Hz')
    try:
        out = plan_output_dir(args.out or Path('report') / 'design', default=args.out is None)
        ctrl = load_node_config(config_path(args.controller_config), 'lqr_controller', _warn)
        design_params = from_flat(LqrDesignParams, {k[len('design.'):]: v for k, v in
                                                    ctrl.items() if k.startswith('design.')})
        est = from_flat(RollEstimatorParams, load_node_config(
            config_path(args.estimator_config), 'roll_estimator', _warn))
        model_file = args.model or ctrl.get('model_file', 'models/paper_t0.yaml')
        model = load_model(config_path(model_file))
        try:
            with warnings.catch_warnings(), np.errstate(all='ignore'):
                warnings.simplefilter('ignore', RuntimeWarning)
                results = design_both(model, design_params, est, args.sample_rate)
        except (np.linalg.LinAlgError, ValueError, ArithmeticError) as exc:
            # Coefficients of wildly different sizes (1e+300): the solvers give up.
            reason = ' '.join(str(exc).split())[:120] or type(exc).__name__
            raise ModelError(f'the design failed numerically on model {model_file} '
                             f'({reason}): rescale the model') from None
    except HisControlError as exc:
        print(f'his_lqr_design: {exc}', file=sys.stderr)
        return 2
    try:
        paths = plots(model, results, make_output_dir(out))
    except HisControlError as exc:
        print(f'his_lqr_design: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        print(f'his_lqr_design: cannot write {out}: {exc.strerror}', file=sys.stderr)
        return 2
    print(report(model, results))
    for path in paths:
        print(f'wrote {path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
