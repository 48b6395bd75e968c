#!/usr/bin/env python3
"""Benchmark: stepped sines against the multisine, rig time to identify T0 within 1 %.

Core only, no ROS: ``RigSimulator`` with ``SimRigParams()`` (the paper's T0, the default LVDT
noise, 0.01 V per sensor = 0.008 deg of roll per sample), the roll computed from the LVDT
voltages, :class:`his_control.core.fvi.FviSession` and the default fit (1 zero, 2 poles,
weights 1/u). Both excitations use the default band (0.1-10 Hz), 20 frequencies or lines and
the same peak roll moment (5 N·m: the sine amplitude of each step, the multisine's peak).

Each method runs a ladder of settings from short to long; every rung is repeated with
``--seeds`` LVDT noise seeds. A rung passes when, for every seed, each of T0's free
coefficients (b1, b0, a1, a0 in deg per kN·m; the fifth, the leading 1 of the denominator, is
exact by the monic form) is within 1 % of the paper's. The table shows the worst error over
the seeds per coefficient and the rig time one run takes; the summary, the shortest passing
rig time of each method.

``--quick`` runs one seed and the two shortest rungs of each method (seconds), so a test can
keep the script working.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from his_control.analysis.fvi_report import coefficient_errors, fit_points
from his_control.core.fvi import FviParams, FviSession
from his_control.core.model_io import load_model
from his_control.core.params import from_flat
from his_control.resources import config_path
from his_control.sim.fvi_harness import run_on_rig
from his_control.sim.rig import RigOutputs, RigSimulator, SimRigParams

TOLERANCE_PCT = 1.0
COEFS = ('b1', 'b0', 'a1', 'a0')

#: (label, parameter overrides), shortest first.
LADDERS: dict[str, list[tuple[str, dict[str, object]]]] = {
    'stepped': [
        ('8 freq, 2 periods, settle 6 s',
         {'count': 8, 'measure_periods': 2, 'measure_min_s': 0.0, 'settle_min_s': 6.0}),
        ('10 freq, 2 periods', {'count': 10, 'measure_periods': 2, 'measure_min_s': 1.0}),
        ('12 freq, 3 periods', {'count': 12, 'measure_periods': 3}),
        ('16 freq, 4 periods', {'count': 16}),
        ('20 freq, 4 periods (default)', {}),
    ],
    'multisine': [
        ('2 periods, settle 6 s',
         {'measure_periods': 2, 'settle_min_s': 6.0, 'ramp_max_s': 1.0}),
        ('2 periods', {'measure_periods': 2}),
        ('3 periods', {'measure_periods': 3}),
        ('4 periods (default)', {}),
        ('8 periods', {'measure_periods': 8}),
    ],
}


@dataclass
class Rung:
    """One setting of one method over the seeds: worst errors (%), rig time, peak roll."""

    method: str
    label: str
    rig_s: float
    worst_pct: dict[str, float]
    peak_roll_deg: float
    wall_s: float

    @property
    def passed(self) -> bool:
        """Every coefficient within the tolerance for every seed."""
        return all(abs(v) < TOLERANCE_PCT for v in self.worst_pct.values())


def run_rung(method: str, label: str, overrides: dict[str, object],
             seeds: list[int]) -> Rung:
    """Identify T0 once per seed with these settings; the worst errors over the seeds."""
    paper = load_model(config_path('models/paper_t0.yaml'))
    params = from_flat(FviParams, {**overrides, 'excitation': method})
    worst = {k: 0.0 for k in COEFS}
    peak = 0.0
    rig_s = 0.0
    start = time.perf_counter()
    for seed in seeds:
        rig = RigSimulator(from_flat(SimRigParams, {'lvdt.seed': seed}), paper.si())
        session = FviSession(params)
        rolls: list[float] = []

        def observe(out: RigOutputs) -> None:
            rolls.append(out.roll_rad)

        rig_s = run_on_rig(session, rig, observer=observe)
        if session.state != 'done':
            raise RuntimeError(f'{method} {label}: {session.state} {session.reason}')
        fit = fit_points(session.points, params.fit)
        errors = coefficient_errors(fit.to_model('kN*m', 'deg'), paper) or {}
        for k in COEFS:
            if abs(errors[k]) > abs(worst[k]):
                worst[k] = errors[k]
        peak = max(peak, math.degrees(float(np.max(np.abs(rolls)))))
    return Rung(method, label, rig_s, worst, peak, time.perf_counter() - start)


def table(rungs: list[Rung], n_seeds: int) -> str:
    """The results as a Markdown table."""
    head = ('| method | setting | rig time (s) | ' + ' | '.join(f'{k} (%)' for k in COEFS) +
            ' | peak roll (deg) | within 1 % |')
    lines = [f'Worst coefficient error over {n_seeds} LVDT noise seed(s), T0 in deg per kN*m',
             '', head, '|' + '---|' * (len(COEFS) + 5)]
    for r in rungs:
        errs = ' | '.join(f'{r.worst_pct[k]:+.3f}' for k in COEFS)
        lines.append(f'| {r.method} | {r.label} | {r.rig_s:.0f} | {errs} | '
                     f'{r.peak_roll_deg:.2f} | {"yes" if r.passed else "no"} |')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the ladders; print the table and the summary."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true',
                    help='one seed, the two shortest rungs of each method')
    ap.add_argument('--seeds', type=int, default=5, help='LVDT noise seeds per rung (5)')
    args = ap.parse_args(argv)
    n_seeds = 1 if args.quick else max(1, args.seeds)
    seeds = list(range(1, n_seeds + 1))
    rungs: list[Rung] = []
    for method, ladder in LADDERS.items():
        for label, overrides in (ladder[:2] if args.quick else ladder):
            r = run_rung(method, label, overrides, seeds)
            rungs.append(r)
            print(f'{method:9s} {label:32s} rig {r.rig_s:6.0f} s  wall {r.wall_s:5.1f} s  '
                  f'worst {max(abs(v) for v in r.worst_pct.values()):.3f} %', flush=True)
    print()
    print(table(rungs, n_seeds))
    print()
    best: dict[str, Rung] = {}
    for r in rungs:
        if r.passed and (r.method not in best or r.rig_s < best[r.method].rig_s):
            best[r.method] = r
    for method in LADDERS:
        if method in best:
            print(f'{method}: within {TOLERANCE_PCT:g} % in {best[method].rig_s:.0f} s of rig '
                  f'time ({best[method].label})')
        else:
            print(f'{method}: no rung run here reached {TOLERANCE_PCT:g} %')
    if len(best) == 2:
        print(f'multisine / stepped rig time: '
              f'{best["multisine"].rig_s / best["stepped"].rig_s:.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
