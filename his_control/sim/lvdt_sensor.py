"""The simulated LVDT: displacement (m) -> voltage (V) with noise, an output rail and faults.

Used by the simulated rig (:mod:`his_control.sim.rig`), one per side. A fault
(:data:`FAULT_MODES`) is injected per sensor and can be changed at run time.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from his_control.core.errors import ConfigError
from his_control.core.params import Params, param
from his_control.core.rig_description import RigDescription

#: the rig description's defaults (config/rig.yaml states the rig's own values)
RIG = RigDescription()

FAULT_MODES = ('none', 'nan', 'inf', 'stuck', 'spike', 'dropout', 'out_of_stroke')


@dataclass(frozen=True)
class LvdtSimParams(Params):
    """The two simulated LVDTs: mounting, transfer (V per m), noise and output rail."""

    lever_arm_m: float = param(RIG.lever_arm_m, 'distance of each LVDT from the roll centre '
                               '(half track)', lo=0.01, hi=5.0)
    sensitivity_v_per_m: float = param(100.0, 'LVDT output per metre of displacement',
                                       lo=1e-3, hi=1e6)
    offset_v: float = param(0.0, 'LVDT output at zero displacement', lo=-100.0, hi=100.0)
    stroke_m: float = param(0.1, 'measuring range either side of zero', lo=1e-4, hi=2.0)
    rail_v: float = param(10.5, 'conditioning electronics saturate at +/- this voltage',
                          lo=1e-3, hi=1000.0)
    noise_std_v: float = param(0.01, 'white noise on each LVDT voltage (1 sigma)',
                               lo=0.0, hi=10.0)
    seed: int = param(1, 'seed of the noise generator (reproducible runs)', lo=0, hi=2**31 - 1)

    def check(self) -> None:
        if abs(self.offset_v) + self.sensitivity_v_per_m * self.stroke_m > self.rail_v * 1.001:
            raise ConfigError(
                f'stroke_m={self.stroke_m} at sensitivity_v_per_m={self.sensitivity_v_per_m} '
                f'and offset_v={self.offset_v} exceeds rail_v={self.rail_v}')


@dataclass(frozen=True)
class LvdtFaultParams(Params):
    """Fault injected into one simulated LVDT (changeable at run time)."""

    mode: str = param('none', 'fault injected into this LVDT', choices=FAULT_MODES)
    spike_v: float = param(2.0, 'size of a spike (mode spike)', lo=0.0, hi=1000.0)
    spike_probability: float = param(0.02, 'chance of a spike per sample (mode spike)',
                                     lo=0.0, hi=1.0)


class LvdtSensorSim:
    """One simulated LVDT: displacement (m) -> voltage (V) with noise, rail and faults."""

    def __init__(self, params: LvdtSimParams, rng: np.random.Generator) -> None:
        self.params = params
        self.fault = LvdtFaultParams()
        self._rng = rng
        self._stuck_v: float | None = None
        self._last_v = params.offset_v

    def set_fault(self, fault: LvdtFaultParams) -> None:
        """Change the injected fault; a new 'stuck' freezes the last output."""
        if fault.mode != 'stuck':
            self._stuck_v = None
        elif self._stuck_v is None:
            self._stuck_v = self._last_v
        self.fault = fault

    def sample(self, z_m: float) -> float | None:
        """Voltage for displacement ``z_m``; None when the sensor drops out (no sample)."""
        p = self.params
        noise = float(self._rng.standard_normal()) * p.noise_std_v if p.noise_std_v else 0.0
        v = p.offset_v + p.sensitivity_v_per_m * z_m + noise
        mode = self.fault.mode
        if mode == 'spike' and self._rng.random() < self.fault.spike_probability:
            v += self.fault.spike_v * (1.0 if self._rng.random() < 0.5 else -1.0)
        v = min(max(v, -p.rail_v), p.rail_v)
        if mode == 'nan':
            return float('nan')
        if mode == 'inf':
            return float('inf')
        if mode == 'dropout':
            return None
        if mode == 'out_of_stroke':
            return p.rail_v
        if mode == 'stuck' and self._stuck_v is not None:
            return self._stuck_v
        self._last_v = v
        return v
