#!/usr/bin/env python3
"""Benchmark of the roll estimator on the simulated rig (core only, no ROS); prints a table.

Runs the rig (``RigSimulator`` with ``SimRigParams()``, the paper's T0, its default LVDT noise)
and feeds its LVDT samples (volts -> m) and actuator states to ``RollEstimator`` with the
default parameters, then reports against the rig's ground truth:

* step drop test: RMS error of the raw measured roll and of the filtered roll, the estimated
  disturbance against the applied moment;
* a sine of roll moment at the plant's resonance (the damped frequency of T0's poles, 2.11 Hz):
  the same RMS errors, and the filter's lag: phase of the true roll minus phase of the
  estimate at the excitation line (single-bin DFT over whole periods), in degrees and ms;
* the time one estimator update takes (a pair completing: pairing, roll, predict, gate,
  update), median and 99th percentile, in microseconds.

``--quick`` runs short records (a couple of seconds) so a test can keep the script working.
"""
from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np

from his_control.core.units import NS
from his_control.core.estimation import RollEstimator, RollEstimatorParams
from his_control.core.lti import TransferFunction
from his_control.core.model_io import load_model
from his_control.resources import config_path
from his_control.sim.rig import RigSimulator, SimRigParams


@dataclass
class Record:
    """Per published sample: time (s), true / measured / filtered roll (rad), d (N·m), µs."""

    t_s: np.ndarray
    truth: np.ndarray
    measured: np.ndarray
    filtered: np.ndarray
    disturbance: np.ndarray
    update_us: np.ndarray
    drop_moment_nm: float


def run_rig(plant: TransferFunction, duration_s: float, drop_at_s: float | None = None,
            sine_nm: float = 0.0, sine_hz: float = 0.0) -> Record:
    """Simulate the rig for ``duration_s`` with a step drop or a sine of roll moment."""
    sp = SimRigParams()
    rig = RigSimulator(sp, plant)
    rig.t_ns = NS   # stamps must be positive for the disturbance input
    est = RollEstimator(RollEstimatorParams(), plant)
    lvdt = sp.lvdt
    rows = []
    drop_k = None if drop_at_s is None else int(round(drop_at_s * sp.publish_rate_hz))
    for k in range(int(round(duration_s * sp.publish_rate_hz))):
        if k == drop_k:
            rig.start_drop('step')
        if sine_nm:
            for _ in range(sp.steps_per_publish):
                rig.offer_disturbance(sine_nm * math.sin(2.0 * math.pi * sine_hz * rig.t_ns / NS),
                                      rig.t_ns)
                rig.step(1)
        else:
            rig.step(sp.steps_per_publish)
        out = rig.outputs()
        est.offer_actuator_state(out.t_ns, out.piston_m, out.piston_speed_m_s)
        z_left = (out.lvdt_left_v - lvdt.offset_v) / lvdt.sensitivity_v_per_m
        z_right = (out.lvdt_right_v - lvdt.offset_v) / lvdt.sensitivity_v_per_m
        est.offer_displacement('left', out.t_ns, z_left)
        t0 = time.perf_counter_ns()
        (e,) = est.offer_displacement('right', out.t_ns, z_right)
        dt_us = (time.perf_counter_ns() - t0) / 1e3
        rows.append((out.t_ns / NS, out.roll_rad, e.measured_roll_rad, e.roll_rad,
                     e.disturbance_nm, dt_us))
    a = np.array(rows)
    return Record(*(a[:, i] for i in range(6)), rig.drop_moment_nm)


def rms(x: np.ndarray) -> float:
    """Root mean square."""
    return float(np.sqrt(np.mean(np.square(x))))


def phase_at(t_s: np.ndarray, y: np.ndarray, f_hz: float) -> float:
    """Phase (rad) of ``y`` at ``f_hz``: single DFT bin over the samples given."""
    return float(np.angle(np.sum(y * np.exp(-2j * np.pi * f_hz * t_s))))


def main() -> None:
    """Run the benchmark and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='short records (a couple of seconds)')
    args = ap.parse_args()
    plant = load_model(config_path('models/paper_t0.yaml')).si()
    poles = plant.poles()
    f_res = float(np.max(np.abs(poles.imag))) / (2.0 * math.pi)
    drop_s, settle_s, sine_s, skip_s = (2.5, 0.5, 3.0, 1.0) if args.quick else \
        (8.0, 1.0, 12.0, 4.0)
    warm = int(0.5 * 200)

    drop = run_rig(plant, drop_s, drop_at_s=settle_s)
    drop_err_raw = rms((drop.measured - drop.truth)[warm:])
    drop_err_filt = rms((drop.filtered - drop.truth)[warm:])
    tail = drop.t_s >= drop.t_s[-1] - 1.0
    d_final = float(np.mean(drop.disturbance[tail]))

    # A 4 N*m sine at the resonance rolls the rig about 2 deg.
    sine = run_rig(plant, sine_s, sine_nm=4.0, sine_hz=f_res)
    keep = sine.t_s >= sine.t_s[0] + skip_s
    periods = math.floor((sine.t_s[keep][-1] - sine.t_s[keep][0]) * f_res)
    keep &= sine.t_s < sine.t_s[keep][0] + periods / f_res
    sine_err_raw = rms((sine.measured - sine.truth)[keep])
    sine_err_filt = rms((sine.filtered - sine.truth)[keep])
    lag = phase_at(sine.t_s[keep], sine.truth[keep], f_res) - \
        phase_at(sine.t_s[keep], sine.filtered[keep], f_res)
    lag = (lag + math.pi) % (2.0 * math.pi) - math.pi
    lag_raw = phase_at(sine.t_s[keep], sine.truth[keep], f_res) - \
        phase_at(sine.t_s[keep], sine.measured[keep], f_res)
    lag_raw = (lag_raw + math.pi) % (2.0 * math.pi) - math.pi

    us = np.concatenate([drop.update_us[1:], sine.update_us[1:]])
    print(f'roll estimator on the simulated rig ({"quick" if args.quick else "full"} run; '
          f'default parameters; LVDT noise 0.01 V at 100 V/m)')
    print()
    print('| scenario | raw measured roll RMS error | filtered roll RMS error | ratio |')
    print('|---|---|---|---|')
    print(f'| step drop ({drop.drop_moment_nm:.2f} N*m, {drop_s:.1f} s) | '
          f'{drop_err_raw * 1e6:.1f} urad | {drop_err_filt * 1e6:.1f} urad | '
          f'{drop_err_filt / drop_err_raw:.3f} |')
    print(f'| sine 4 N*m at {f_res:.3f} Hz ({periods} periods) | {sine_err_raw * 1e6:.1f} urad '
          f'| {sine_err_filt * 1e6:.1f} urad | {sine_err_filt / sine_err_raw:.3f} |')
    print()
    print('| figure | value |')
    print('|---|---|')
    d_err_pct = 100.0 * (d_final / drop.drop_moment_nm - 1.0)
    print(f'| estimated disturbance, last 1 s of the drop | {d_final:.2f} N*m '
          f'(applied {drop.drop_moment_nm:.2f}, {d_err_pct:+.1f} %) |')
    print(f'| filter lag at {f_res:.3f} Hz | {math.degrees(lag):.3f} deg = '
          f'{lag / (2 * math.pi * f_res) * 1e3:.3f} ms |')
    print(f'| raw measurement lag at {f_res:.3f} Hz | {math.degrees(lag_raw):.3f} deg |')
    print(f'| estimator update time, median / p99 ({us.size} updates) | '
          f'{np.median(us):.1f} / {np.percentile(us, 99):.1f} us |')


if __name__ == '__main__':
    main()
