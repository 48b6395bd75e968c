#!/usr/bin/env python3
"""Benchmark: FVI of rigs nobody has identified, with amplitude ranging and refinement.

Core only, no ROS: :func:`his_control.sim.fvi_unknown.identify` runs ``fvi_sweep``'s session
on the simulated rig (``RigSimulator``, the default LVDT noise, the roll from the LVDT
voltages) with ``ranging.enabled`` and ``refine.enabled`` and every other parameter at its
default (band 0.1-10 Hz, 20 lines, target roll 1 deg, at most 50 N*m, tolerances 0.1 % on
f_n and 2 % on zeta, both 2 standard uncertainties), for T0 and the plants of
:data:`his_control.sim.fvi_unknown.PLANTS`. Nothing about the plant is given to the sweep.

The table: the plant and its true natural frequency and damping; what was identified, each
with its standard uncertainty (k = 1, linearised fit covariance); the worst relative error of
the identified frequency response over 0.1-10 Hz against the true one; the natural
frequency's error; the rig time; the moments each stage chose (N*m: a sine's amplitude, a
multisine's peak; the number of segments in brackets); whether the refinement reached its
tolerance. Acceptance: FRF within 2 %, natural frequency within 0.5 %.

``--baseline`` adds the same runs with ranging and refinement off (the sweep as configured:
5 N*m, settle 8 s), for comparison. ``--quick``: T0 and the lightly damped plant, multisine.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

from his_control.sim.fvi_unknown import PLANTS, Outcome, identify, natural, plant

FRF_TOL = 0.02
WN_TOL = 0.005
ADAPTIVE = {'ranging.enabled': True, 'refine.enabled': True}


def amplitudes(out: Outcome) -> str:
    """``probe 1 (5); sweep 4.3-50 (20); refine 35-50 (12)``."""
    parts = []
    for stage, values in out.amplitudes.items():
        lo, hi = min(values), max(values)
        span = f'{lo:.3g}' if f'{lo:.3g}' == f'{hi:.3g}' else f'{lo:.3g}-{hi:.3g}'
        parts.append(f'{stage} {span} ({len(values)})')
    return '; '.join(parts)


def row(name: str, excitation: str, out: Outcome) -> str:
    """One table row."""
    wn, zeta = natural(plant(name))
    true = f'{wn / (2 * math.pi):.4g} Hz, {zeta:.4g}'
    r = out.resonance
    if out.fit is None or r is None:
        return (f'| {name} | {excitation} | {true} | failed: {out.why} | | | | '
                f'{out.rig_s:.0f} | {amplitudes(out)} | |')
    verdict = {True: 'yes', False: 'no', None: '-'}[out.session.planner.converged]
    ok = out.frf_error < FRF_TOL and abs(out.wn_error) < WN_TOL
    return (f'| {name} | {excitation} | {true} | {r.f_hz:.5f} +/- {r.f_std_hz:.2g} Hz | '
            f'{r.zeta:.5f} +/- {r.zeta_std:.2g} | {100 * out.frf_error:.3f} | '
            f'{100 * out.wn_error:+.4f} | {out.rig_s:.0f} | {amplitudes(out)} | '
            f'{verdict} | {"yes" if ok else "NO"} |')


HEAD = ('| plant | excitation | true f_n, zeta | identified f_n (+/- u) | identified zeta '
        '(+/- u) | worst FRF error 0.1-10 Hz (%) | f_n error (%) | rig time (s) | moments '
        'chosen (N*m) | within tolerance | accepted |')


def main(argv: list[str] | None = None) -> int:
    """Run the plants; print the table."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='T0 and the lightly damped plant, '
                    'multisine')
    ap.add_argument('--excitation', choices=('stepped', 'multisine', 'both'), default='both')
    ap.add_argument('--baseline', action='store_true',
                    help='also run each with ranging and refinement off')
    ap.add_argument('--seed', type=int, default=1, help='LVDT noise seed (1)')
    args = ap.parse_args(argv)
    names = ['T0', 'light'] if args.quick else ['T0'] + [p.name for p in PLANTS]
    methods = ['multisine'] if args.quick else \
        (['stepped', 'multisine'] if args.excitation == 'both' else [args.excitation])
    modes = [('adaptive', ADAPTIVE)] + ([('as configured', {})] if args.baseline else [])
    tables: dict[str, list[str]] = {m: [] for m, _ in modes}
    accepted = True
    for mode, over in modes:
        for method in methods:
            for name in names:
                t = time.process_time()
                out = identify(plant(name), {'excitation': method, **over}, seed=args.seed)
                line = row(name, method, out)
                tables[mode].append(line)
                if mode == 'adaptive':
                    accepted &= line.endswith('| yes |')
                print(f'{mode:13s} {method:9s} {name:10s} rig {out.rig_s:6.0f} s  cpu '
                      f'{time.process_time() - t:5.1f} s  FRF {100 * out.frf_error:.3f} %',
                      flush=True)
    for mode, _ in modes:
        print()
        print(f'{"With ranging and refinement" if mode == "adaptive" else "As configured"} '
              f'(LVDT noise seed {args.seed}):')
        print()
        print(HEAD)
        print('|' + '---|' * 11)
        print('\n'.join(tables[mode]))
    print()
    print(f'acceptance (FRF within {100 * FRF_TOL:g} %, f_n within {100 * WN_TOL:g} %) with '
          f'ranging and refinement: {"every plant" if accepted else "NOT every plant"}')
    return 0 if accepted else 1


if __name__ == '__main__':
    sys.exit(main())
