"""Core speed: one rig step, one controller step, one chain sample; batch drop tests.

Prints a table (median and p99 per call, microseconds) and how much faster than real time a
whole simulated drop test (rig + LVDT checks + Kalman filter + LQR, no ROS) runs. A benchmark,
not a test: the machine is shared, figures vary run to run.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from his_control.core.units import NS
from his_control.core.closed_loop import ChainParams, ControlChain
from his_control.core.controller import LqrControllerParams, make_controller
from his_control.core.model_io import load_model
from his_control.core.params import from_flat
from his_control.resources import config_path
from his_control.sim.drop_test import simulate_drop
from his_control.sim.rig import RigSimulator, SimRigParams


def timed(fn: object, n: int) -> np.ndarray:
    """Per-call wall time of ``fn()`` over ``n`` calls, microseconds."""
    out = np.empty(n)
    for k in range(n):
        t = time.perf_counter_ns()
        fn()  # type: ignore[operator]
        out[k] = (time.perf_counter_ns() - t) / 1e3
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true', help='a few seconds, for the tests')
    args = parser.parse_args()
    n = 2000 if args.quick else 20000
    t0 = load_model(config_path('models/paper_t0.yaml')).si()
    rig = RigSimulator(SimRigParams(), t0)
    rig.start_drop('step')
    rows = [('rig physics step (1 ms)', timed(lambda: rig.step(1), n))]
    rows.append(('rig outputs + LVDT noise', timed(rig.outputs, n)))
    ctrl = make_controller(from_flat(LqrControllerParams, {'mode': 'active'}), t0)
    state = {'t': NS}

    def control_step() -> None:
        state['t'] += 5_000_000
        ctrl.offer_piston(0.001, state['t'])
        ctrl.on_estimate(state['t'], True, np.array([0.01, 0.0]))
    rows.append(('controller step', timed(control_step, n)))
    active = from_flat(LqrControllerParams, {'mode': 'active'})
    chain = ControlChain(ChainParams(controller=active), t0, rig.t_ns)

    def chain_step() -> None:
        rig.step(5)
        out = rig.outputs()
        chain.on_actuator(out.t_ns, out.piston_m, out.piston_speed_m_s)
        chain.on_lvdt('left', out.t_ns, out.lvdt_left_v)
        for cmd in chain.on_lvdt('right', out.t_ns, out.lvdt_right_v):
            rig.offer_command(cmd.speed_rad_s, out.t_ns)
    rows.append(('chain sample: 2 LVDT checks + Kalman update + LQR (+5 rig steps)',
                 timed(chain_step, n // 4)))
    print(f'core speed on {os.cpu_count()} cores (median / p99, us per call)')
    print('| what | median (us) | p99 (us) |')
    print('|---|---|---|')
    for name, t in rows:
        print(f'| {name} | {np.median(t):.1f} | {np.percentile(t, 99):.1f} |')
    duration = 2.0 if args.quick else 10.0
    for preset, mode in (('moderate', 'passive'), ('aggressive', 'active')):
        params = ChainParams(controller=from_flat(LqrControllerParams,
                                                  {'mode': mode, 'design.preset': preset}))
        start = time.perf_counter()
        simulate_drop(SimRigParams(), t0, params, t0, 'step', duration, settle_s=0.5)
        wall = time.perf_counter() - start
        print(f'batch drop test ({mode} {preset if mode == "active" else ""}, '
              f'{duration + 0.5:.1f} s of rig time): {wall:.2f} s wall, '
              f'x{(duration + 0.5) / wall:.1f} real time')


if __name__ == '__main__':
    main()
