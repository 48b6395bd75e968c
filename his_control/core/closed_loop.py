"""The sensing and control chain without a ROS graph, and drop tests on the simulated rig.

:class:`ControlChain` is what the nodes do, one sample at a time, with the same core objects:
two :class:`LvdtChecker` (lvdt_driver), one :class:`RollEstimator` (roll_estimator), one
:class:`LqrController` (lqr_controller). It takes raw LVDT voltages and actuator states and
returns the motor speed command, so it serves both a batch simulation on the rig
(:func:`simulate_drop`) and an offline replay of recorded LVDT signals.

In :func:`simulate_drop` each published sample of the rig goes through the chain and the
command it returns is applied from the next physics step on: the loop delay is one physics
step plus the sample hold, less than the graph's (which adds transport and scheduling).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from his_control.core.controller import Command, LqrController, LqrControllerParams
from his_control.core.estimation import RollEstimate, RollEstimator, RollEstimatorParams
from his_control.core.lqr import design_lqr
from his_control.core.lti import FloatArray, TransferFunction
from his_control.core.lvdt.checks import LvdtChecker
from his_control.core.lvdt.params import LvdtDriverParams
from his_control.core.metrics import ResponseMetrics, response_metrics
from his_control.core.rig import NS, RigSimulator, SimRigParams


@dataclass(frozen=True)
class ChainParams:
    """The parameters of the three nodes of the chain (their YAML sections)."""

    lvdt_left: LvdtDriverParams = field(default_factory=lambda: LvdtDriverParams(side='left'))
    lvdt_right: LvdtDriverParams = field(
        default_factory=lambda: LvdtDriverParams(side='right'))
    estimator: RollEstimatorParams = field(default_factory=RollEstimatorParams)
    controller: LqrControllerParams = field(default_factory=LqrControllerParams)


class ControlChain:
    """LVDT checks -> estimator -> LQR; feed it samples in time order."""

    def __init__(self, params: ChainParams, design_plant_si: TransferFunction,
                 start_ns: int) -> None:
        self.params = params
        self.checkers = {'left': LvdtChecker(params.lvdt_left, start_ns),
                         'right': LvdtChecker(params.lvdt_right, start_ns)}
        self.estimator = RollEstimator(params.estimator, design_plant_si)
        self.controller = LqrController(params.controller,
                                        design_lqr(design_plant_si, params.controller.design))
        self.last_estimate: RollEstimate | None = None
        self.last_command = Command(0.0, 'stale')

    def on_lvdt(self, side: str, t_ns: int, volts: float | None) -> list[Command]:
        """One raw LVDT reading (None: no sample); the commands its estimates produced."""
        checker = self.checkers[side]
        if volts is None:
            checker.poll(t_ns)
            return []
        verdict = checker.update(volts, t_ns)
        if verdict.z_m is None:
            return []
        cmds = []
        for est in self.estimator.offer_displacement(side, t_ns, verdict.z_m):
            self.last_estimate = est
            cmds.append(self._command(est))
        return cmds

    def on_actuator(self, t_ns: int, piston_m: float, piston_speed_m_s: float) -> None:
        """The measured piston position and speed."""
        self.estimator.offer_actuator_state(t_ns, piston_m, piston_speed_m_s)
        self.controller.offer_piston(piston_m, t_ns)

    def tick(self, t_ns: int) -> Command | None:
        """The timers of the nodes: estimator predictions, controller watchdog."""
        est = self.estimator.tick(t_ns)
        if est is not None:
            self.last_estimate = est
            return self._command(est)
        cmd = self.controller.watchdog(t_ns)
        if cmd is not None:
            self.last_command = cmd
        return cmd

    def _command(self, est: RollEstimate) -> Command:
        n = self.controller.design.K_si.size - 2
        cmd = self.controller.on_estimate(est.t_ns, est.valid, est.x[:n])
        self.estimator.offer_motor_command(cmd.speed_rad_s)
        self.last_command = cmd
        return cmd


@dataclass(frozen=True)
class DropTrace:
    """A simulated drop test, one row per published sample, from the drop on (SI units)."""

    label: str
    t_s: FloatArray
    roll_rad: FloatArray
    roll_estimate_rad: FloatArray
    command_rad_s: FloatArray
    piston_m: FloatArray
    motor_speed_rad_s: FloatArray
    p_max_pa: FloatArray
    drop_value: float


@dataclass(frozen=True)
class DropResult:
    """The figures of one drop test."""

    label: str
    metrics: ResponseMetrics         # on roll in degrees
    max_travel_m: float
    max_speed_rad_s: float
    peak_pressure_pa: float
    estimate_rms_error_rad: float


def simulate_drop(rig_params: SimRigParams, rig_plant_si: TransferFunction,
                  chain_params: ChainParams, design_plant_si: TransferFunction,
                  mode: str = 'step', duration_s: float = 10.0, settle_s: float = 1.0,
                  label: str = '') -> DropTrace:
    """Run the chain on the rig: ``settle_s`` at rest (filter warm-up), then the drop.

    The trace runs ``duration_s`` from the drop instant (for a release: when the frame is let
    go, after ``drop.hold_s`` held at the angle). The controller is passive until the drop
    instant and takes its configured mode then: held by the crane, an active loop would wind
    its roll integral up against the crane and throw the frame over when let go.
    """
    rig = RigSimulator(rig_params, rig_plant_si)
    engaged = chain_params.controller
    chain = ControlChain(replace(chain_params, controller=replace(engaged, mode='passive')),
                         design_plant_si, rig.t_ns)
    steps = rig_params.steps_per_publish
    n_settle = int(round(settle_s * rig_params.publish_rate_hz))
    n_run = int(round(duration_s * rig_params.publish_rate_hz))
    rows: list[tuple[float, ...]] = []
    drop_value = float('nan')
    k = 0
    while len(rows) < n_run:
        if k == n_settle:
            drop_value = rig.start_drop(mode)
        k += 1
        rig.step(steps)
        if rig.drop_active and chain.controller.params is not engaged:
            chain.controller.swap(engaged, chain.controller.design)
        out = rig.outputs()
        chain.on_actuator(out.t_ns, out.piston_m, out.piston_speed_m_s)
        cmds = chain.on_lvdt('left', out.t_ns, out.lvdt_left_v)
        cmds += chain.on_lvdt('right', out.t_ns, out.lvdt_right_v)
        tick = chain.tick(out.t_ns)
        if tick is not None:
            cmds.append(tick)
        for cmd in cmds:
            rig.offer_command(cmd.speed_rad_s, out.t_ns)
        if rig.drop_active:
            est = chain.last_estimate
            rows.append((out.t_ns, out.roll_rad, est.roll_rad if est else math.nan,
                         chain.last_command.speed_rad_s, out.piston_m, out.motor_speed_rad_s,
                         max(out.p1_pa, out.p2_pa)))
    a = np.array(rows)
    t0 = float(rig.drop_start_ns or a[0, 0])
    return DropTrace(label or mode, (a[:, 0] - t0) / NS, a[:, 1], a[:, 2], a[:, 3], a[:, 4],
                     a[:, 5], a[:, 6], drop_value)


def drop_result(trace: DropTrace, mode: str, band_abs_deg: float | None = None) -> DropResult:
    """Peak, settling, travel, speed, pressure of a drop trace (roll in degrees)."""
    t = np.r_[0.0, trace.t_s]
    if mode == 'step':
        roll = np.r_[0.0, np.degrees(trace.roll_rad)]
        m = response_metrics(t, roll, initial=0.0, band_abs=band_abs_deg)
    else:
        roll = np.r_[math.degrees(trace.drop_value), np.degrees(trace.roll_rad)]
        m = response_metrics(t, roll, final=0.0, band_abs=band_abs_deg)
    ok = np.isfinite(trace.roll_estimate_rad)
    err = trace.roll_estimate_rad[ok] - trace.roll_rad[ok]
    return DropResult(trace.label, m, float(np.max(np.abs(trace.piston_m))),
                      float(np.max(np.abs(trace.motor_speed_rad_s))),
                      float(np.nanmax(trace.p_max_pa)),
                      float(np.sqrt(np.mean(err ** 2))) if err.size else math.nan)
