"""The chain without ROS: drop tests on the simulated rig, passive vs the two presets."""
from __future__ import annotations

import math

import pytest

from his_control.core.closed_loop import ChainParams, drop_result
from his_control.core.controller import LqrControllerParams
from his_control.core.lti import TransferFunction
from his_control.core.model_io import load_model
from his_control.core.params import from_flat
from his_control.resources import config_path
from his_control.sim.drop_test import simulate_drop
from his_control.sim.rig import SimRigParams


@pytest.fixture(scope='module')
def t0_si() -> TransferFunction:
    return load_model(config_path('models/paper_t0.yaml')).si()


def run(t0_si: TransferFunction, mode: str, ctrl: dict[str, object]) -> object:
    chain = ChainParams(controller=from_flat(LqrControllerParams, ctrl))
    return drop_result(simulate_drop(SimRigParams(), t0_si, chain, t0_si, mode, 7.0), mode)


@pytest.mark.parametrize('mode', ['step', 'release'])
def test_active_presets_beat_passive(t0_si: TransferFunction, mode: str) -> None:
    passive = run(t0_si, mode, {'mode': 'passive'})
    moderate = run(t0_si, mode, {'mode': 'active', 'design.preset': 'moderate'})
    aggressive = run(t0_si, mode, {'mode': 'active', 'design.preset': 'aggressive'})
    assert passive.metrics.peak == pytest.approx(4.56, abs=0.05)
    assert passive.metrics.settling_time_s == pytest.approx(5.0, abs=0.1)
    assert passive.max_travel_m == 0.0                     # passive: actuator held
    for r in (moderate, aggressive):
        assert r.metrics.settling_time_s < 0.8 * passive.metrics.settling_time_s
        assert abs(r.metrics.final) < 0.02                 # the roll integral
        assert r.max_travel_m <= 0.035 + 1e-9              # the soft travel limit
        assert r.estimate_rms_error_rad < 3e-4             # the estimate follows the truth
    if mode == 'step':
        assert aggressive.metrics.peak < moderate.metrics.peak < passive.metrics.peak
        assert aggressive.metrics.peak < 0.6 * passive.metrics.peak
    else:                                                  # released from the same angle
        assert math.isclose(moderate.metrics.peak, passive.metrics.peak, rel_tol=1e-6)
