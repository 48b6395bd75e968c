"""The controller's safety rules, each with a case that fails without it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from his_control.core.units import NS
from his_control.core.controller import LqrControllerParams, LqrController, make_controller
from his_control.core.errors import ConfigError, SampleError
from his_control.core.lqr import LqrDesignParams, design_lqr
from his_control.core.lti import TransferFunction
from his_control.core.metrics import response_metrics
from his_control.core.model_io import load_model
from his_control.core.params import from_flat
from his_control.resources import config_path
from his_control.sim.rig import RigSimulator, SimRigParams

MS = 1_000_000


@pytest.fixture(scope='module')
def t0_si() -> TransferFunction:
    return load_model(config_path('models/paper_t0.yaml')).si()


def active(t0_si: TransferFunction, **values: object) -> LqrController:
    return make_controller(from_flat(LqrControllerParams, {'mode': 'active', **values}), t0_si)


def test_command_is_minus_k_z(t0_si: TransferFunction) -> None:
    c = active(t0_si)
    c.offer_piston(0.002, NS)
    states = np.array([0.01, -0.03])                   # x1 (roll rad), x2
    cmd = c.on_estimate(NS, True, states)
    z = np.array([0.002, -0.03, 0.01, 0.0])            # [x_a, x2, x1, int x1]
    assert cmd.speed_rad_s == pytest.approx(-float(c.design.K_si @ z))
    assert cmd.status == 'active' and not cmd.saturated


def test_passive_invalid_nan_and_missing_actuator_give_zero(t0_si: TransferFunction) -> None:
    c = make_controller(LqrControllerParams(), t0_si)  # default mode: passive
    c.offer_piston(0.0, NS)
    assert c.on_estimate(NS, True, np.array([0.05, 0.0])).speed_rad_s == 0.0
    c = active(t0_si)
    assert c.on_estimate(NS, True, np.array([0.05, 0.0])).status == 'no_actuator'
    c.offer_piston(0.0, NS)
    assert c.on_estimate(NS, False, np.array([0.05, 0.0])).status == 'invalid'
    assert c.on_estimate(NS, True, np.array([math.nan, 0.0])).speed_rad_s == 0.0
    assert c.on_estimate(NS, True, np.array([0.05])).status == 'invalid'   # wrong state count
    with pytest.raises(SampleError):
        c.offer_piston(math.inf, NS)
    # the piston position goes stale: stop
    assert c.on_estimate(NS + 200 * MS, True, np.array([0.05, 0.0])).status == 'no_actuator'


def test_saturation(t0_si: TransferFunction) -> None:
    c = active(t0_si, max_speed_rad_s=50.0)
    c.offer_piston(0.0, NS)
    cmd = c.on_estimate(NS, True, np.array([0.2, 0.0]))
    assert abs(cmd.unconstrained_rad_s) > 50.0
    assert abs(cmd.speed_rad_s) == 50.0 and cmd.saturated


def test_never_commands_into_a_travel_limit(t0_si: TransferFunction) -> None:
    c = active(t0_si)
    lim = c.params.travel_limit_m
    k = c.design.K_si                       # u = -(k0 x_a + k1 x2 + k2 x1 + k3 int)

    def roll_for(u: float, piston: float) -> np.ndarray:
        """The roll (x1) that makes the unconstrained command ``u`` at ``piston``."""
        return np.array([-(u + k[0] * piston) / k[2], 0.0])

    for side in (1.0, -1.0):
        c.offer_piston(side * lim, NS)
        cmd = c.on_estimate(NS, True, roll_for(side * 100.0, side * lim))
        assert cmd.unconstrained_rad_s == pytest.approx(side * 100.0)
        assert cmd.speed_rad_s == 0.0 and cmd.travel_limited        # at the limit: stop
        piston = side * (lim - 0.5 * c.params.brake_distance_m)
        c.offer_piston(piston, NS)
        cmd = c.on_estimate(NS, True, roll_for(side * 300.0, piston))
        assert side * cmd.speed_rad_s == pytest.approx(0.5 * c.params.max_speed_rad_s)
        c.offer_piston(side * lim, NS)                               # away: allowed
        cmd = c.on_estimate(NS, True, roll_for(-side * 100.0, side * lim))
        assert cmd.speed_rad_s == pytest.approx(-side * 100.0) and not cmd.travel_limited


def test_anti_windup_freezes_the_integral_while_limited(t0_si: TransferFunction) -> None:
    def run(c: LqrController, steps: int) -> float:
        u = 0.0
        for k in range(steps):
            c.offer_piston(0.0, NS + k * 5 * MS)
            u = c.on_estimate(NS + k * 5 * MS, True, np.array([0.05, 0.0])).unconstrained_rad_s
        return u

    c = active(t0_si, max_speed_rad_s=1.0)
    u = run(c, 400)
    # The integral unwinds until the command reaches the limit, then stops growing: the
    # unconstrained command stays within one integration step of the saturation.
    step = abs(c.design.K_si[-1]) * 0.05 * 0.005
    assert 1.0 <= abs(u) <= 1.0 + step * 1.01
    free = active(t0_si, max_speed_rad_s=5000.0)
    assert abs(run(free, 400)) > 100.0                 # without saturation it keeps growing
    clamp = active(t0_si, integral_limit_rad_s=0.0001, max_speed_rad_s=5000.0)
    run(clamp, 400)
    assert clamp.integral == pytest.approx(0.0001)


def test_watchdog(t0_si: TransferFunction) -> None:
    c = active(t0_si)
    assert c.watchdog(NS).status == 'stale'            # nothing received yet
    c.offer_piston(0.0, NS)
    c.on_estimate(NS, True, np.array([0.01, 0.0]))
    assert c.watchdog(NS + 40 * MS) is None
    assert c.watchdog(NS + 60 * MS).speed_rad_s == 0.0


def test_an_invalid_estimate_is_not_reported_stale(t0_si: TransferFunction) -> None:
    """Invalid estimates still coming: each is answered 'invalid' (zero), and the watchdog,
    which is for estimates that stop coming, stays quiet; it stops the motor once they stop."""
    c = active(t0_si)
    c.offer_piston(0.0, NS)
    assert c.on_estimate(NS, True, np.array([0.01, 0.0])).status == 'active'
    t = NS
    for _ in range(20):                                  # 100 Hz invalid predictions
        t += 10 * MS
        cmd = c.on_estimate(t, False, np.array([0.01, 0.0]))
        assert (cmd.status, cmd.speed_rad_s) == ('invalid', 0.0)
        assert c.watchdog(t + 5 * MS) is None
    assert c.count['stale'] == 0
    assert c.watchdog(t + 60 * MS).status == 'stale'


def test_swap_is_whole_and_bumpless(t0_si: TransferFunction) -> None:
    passive = make_controller(LqrControllerParams(), t0_si)
    passive.integral = 0.3
    params = from_flat(LqrControllerParams, {'mode': 'active', 'design.preset': 'aggressive'})
    design = design_lqr(t0_si, params.design)
    passive.swap(params, design)
    assert passive.design is design and passive.integral == 0.0
    third = design_lqr(TransferFunction.from_coefficients([1.0], [1.0, 2.0, 3.0, 4.0]),
                       LqrDesignParams())
    with pytest.raises(ConfigError, match='state count'):
        passive.swap(params, third)


def test_params_refused() -> None:
    with pytest.raises(ConfigError, match='brake_distance_m'):
        from_flat(LqrControllerParams, {'brake_distance_m': 0.05})
    with pytest.raises(ConfigError, match='one of'):
        from_flat(LqrControllerParams, {'design.preset': 'wild'})


@pytest.mark.parametrize('preset,max_peak', [('moderate', 4.1), ('aggressive', 2.3)])
def test_closed_loop_drop_on_the_rig_with_true_states(t0_si: TransferFunction, preset: str,
                                                      max_peak: float) -> None:
    """State feedback from the rig's own states: the LQR alone, before the estimator."""
    rig = RigSimulator(SimRigParams(), t0_si)
    c = active(t0_si, **{'design.preset': preset})
    rig.start_drop('step')
    roll, travel = [], []
    for _ in range(1600):                      # 8 s at 200 Hz
        rig.step(5)
        out = rig.outputs()
        c.offer_piston(out.piston_m, out.t_ns)
        rig.offer_command(c.on_estimate(out.t_ns, True, rig.plant_states()).speed_rad_s,
                          out.t_ns)
        roll.append(math.degrees(out.roll_rad))
        travel.append(abs(out.piston_m))
    m = response_metrics(np.arange(1601) * 0.005, np.r_[0.0, roll], initial=0.0)
    assert m.peak < max_peak
    assert abs(m.final) < 0.01                 # the roll integral brings it back to zero
    assert m.settling_time_s is not None and m.settling_time_s < 4.0
    assert max(travel) <= c.params.travel_limit_m + 1e-9
