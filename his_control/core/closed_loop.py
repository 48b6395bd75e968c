"""The sensing and control chain without a ROS graph, and the figures of a drop test.

:class:`ControlChain` is what the nodes do, one sample at a time, with the same core objects:
two :class:`LvdtChecker` (lvdt_driver), one :class:`RollEstimator` (roll_estimator), one
:class:`LqrController` (lqr_controller). It takes raw LVDT voltages and actuator states and
returns the motor speed command, so it serves both a batch simulation on the rig
(:func:`his_control.sim.drop_test.simulate_drop`) and an offline replay of recorded LVDT
signals. :func:`drop_result` gives the figures of a drop test's trace.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from his_control.core.controller import Command, LqrController, LqrControllerParams
from his_control.core.estimation import RollEstimate, RollEstimator, RollEstimatorParams
from his_control.core.lqr import design_lqr
from his_control.core.lti import FloatArray, TransferFunction
from his_control.core.lvdt.checks import LvdtChecker
from his_control.core.lvdt.params import LvdtDriverParams
from his_control.core.metrics import ResponseMetrics, response_metrics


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
