"""The simulated rig: drop test sizing, actuator direction and limits, gates, other plants."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.signal as sig

from his_control.core.units import NS
from his_control.core.errors import ConfigError, SampleError
from his_control.core.lti import TransferFunction
from his_control.core.lvdt.geometry import roll_from_displacements
from his_control.core.metrics import response_metrics
from his_control.core.model_io import load_model
from his_control.core.params import from_flat
from his_control.resources import config_path
from his_control.sim.lvdt_sensor import LvdtFaultParams
from his_control.sim.rig import RigSimulator, SimRigParams


@pytest.fixture
def t0_si() -> TransferFunction:
    return load_model(config_path('models/paper_t0.yaml')).si()


def run(rig: RigSimulator, seconds: float, command: float | None = None) -> np.ndarray:
    """Roll angle (rad) at every physics step; refreshes a speed command if given."""
    steps = int(round(seconds * rig.params.physics_rate_hz))
    out = np.empty(steps)
    for k in range(steps):
        if command is not None:
            rig.offer_command(command, rig.t_ns)
        rig.step()
        out[k] = rig.roll_rad()
    return out


def test_passive_step_drop_peaks_at_paper_value(t0_si: TransferFunction) -> None:
    rig = RigSimulator(SimRigParams(), t0_si)
    moment = rig.start_drop('step')
    roll = np.degrees(run(rig, 12.0))
    t = np.arange(1, roll.size + 1) / 1000.0
    final = math.degrees(t0_si.dc_gain() * moment)
    m = response_metrics(np.r_[0.0, t], np.r_[0.0, roll], final=final, initial=0.0)
    assert m.peak == pytest.approx(4.56, abs=0.05)
    assert m.settling_time_s == pytest.approx(5.0, abs=0.15)  # 2 % of final: 5.01 s
    assert moment == pytest.approx(41.22, abs=0.05)            # 4.56 deg / 110.6 deg/(kN*m)


def test_rig_roll_matches_scipy_for_the_drop(t0_si: TransferFunction) -> None:
    rig = RigSimulator(SimRigParams(), t0_si)
    moment = rig.start_drop('step')
    roll = run(rig, 4.0)
    t = np.arange(roll.size + 1) / 1000.0
    _, ref = sig.step((list(t0_si.num), list(t0_si.den)), T=t)
    np.testing.assert_allclose(roll, moment * ref[1:], atol=1e-6 * np.max(np.abs(roll)), rtol=0)


def test_release_drop_settles_in_paper_time(t0_si: TransferFunction) -> None:
    rig = RigSimulator(from_flat(SimRigParams, {'drop.hold_s': 0.0}), t0_si)
    angle = rig.start_drop('release')
    assert rig.drop_active
    roll = np.r_[angle, run(rig, 10.0)]
    t = np.arange(roll.size) / 1000.0
    m = response_metrics(t, roll, final=0.0)
    assert math.degrees(m.peak) == pytest.approx(4.56, abs=1e-9)
    assert m.settling_time_s == pytest.approx(5.0, abs=0.05)


def test_actuator_opposes_roll_as_configured(t0_si: TransferFunction) -> None:
    p = SimRigParams()
    rig = RigSimulator(p, t0_si)
    speed = 20.0
    run(rig, 0.5, command=speed)       # piston moves at lead/(2 pi) * speed
    lead = p.actuator.lead_m_per_rev / (2 * math.pi)
    out = rig.outputs()
    assert out.motor_speed_rad_s == pytest.approx(speed, rel=1e-3)
    # speed loop lag tau: travel = lead * speed * (T - tau (1 - e^{-T/tau}))
    tau = p.actuator.speed_time_constant_s
    expected = lead * speed * (0.5 - tau * (1 - math.exp(-0.5 / tau)))
    assert out.piston_m == pytest.approx(expected, rel=1e-6)
    # then hold the piston: the roll settles at -T0(0) * g * x_a (anti-roll moment)
    roll = run(rig, 15.0, command=0.0)
    xa = rig.outputs().piston_m
    assert roll[-1] == pytest.approx(-t0_si.dc_gain() * p.actuator.moment_gain_nm_per_m * xa,
                                     rel=1e-3)
    assert roll[-1] < 0.0
    assert rig.outputs().his_moment_nm == pytest.approx(p.actuator.moment_gain_nm_per_m * xa)


def test_speed_limit_and_travel_limit(t0_si: TransferFunction) -> None:
    p = SimRigParams()
    rig = RigSimulator(p, t0_si)
    run(rig, 2.0, command=1e4)
    out = rig.outputs()
    assert out.motor_command_rad_s == p.actuator.max_speed_rad_s
    assert out.piston_m == pytest.approx(p.actuator.travel_limit_m)
    assert out.motor_speed_rad_s == 0.0  # stalled against the end stop
    run(rig, 0.3, command=-1e4)
    assert rig.outputs().piston_m < p.actuator.travel_limit_m


def test_stale_and_bad_commands_never_move_the_motor(t0_si: TransferFunction) -> None:
    rig = RigSimulator(SimRigParams(), t0_si)
    rig.t_ns = 10 * NS
    for bad in (float('nan'), float('inf'), -float('inf')):
        with pytest.raises(SampleError, match='non-finite'):
            rig.offer_command(bad, rig.t_ns)
    with pytest.raises(SampleError, match='stale'):
        rig.offer_command(50.0, rig.t_ns - NS)
    with pytest.raises(SampleError, match='unstamped'):
        rig.offer_command(50.0, 0)
    run(rig, 0.2)
    assert rig.outputs().piston_m == 0.0
    assert rig.command_gate.rejected == 5
    # a good command, then silence: the motor stops after the command timeout
    rig.offer_command(50.0, rig.t_ns)
    run(rig, 0.05)
    assert rig.outputs().motor_command_rad_s == 50.0
    run(rig, 0.3)
    out = rig.outputs()
    assert out.motor_command_rad_s == 0.0 and abs(out.motor_speed_rad_s) < 1e-6
    assert rig.command_gate.timed_out


def test_another_plant_changes_the_rig(tmp_path: Path) -> None:
    path = tmp_path / 'other.yaml'
    path.write_text('num: [400.0]\nden: [1.0, 4.0, 400.0]\ninput_unit: N*m\n'
                    'output_unit: rad\n')
    other = load_model(path).si()
    p = from_flat(SimRigParams, {'drop.mode': 'step', 'drop.moment_nm': 0.01})
    rig = RigSimulator(p, other)
    rig.start_drop()
    roll = run(rig, 6.0)
    t = np.arange(roll.size + 1) / 1000.0
    _, ref = sig.step(([400.0], [1.0, 4.0, 400.0]), T=t)
    np.testing.assert_allclose(roll, 0.01 * ref[1:], atol=1e-9)
    assert roll[-1] == pytest.approx(0.01, rel=1e-3)   # unit DC gain
    # the oscillation is at this plant's 20 rad/s, not T0's 13.3 rad/s
    peaks = np.flatnonzero((roll[1:-1] > roll[:-2]) & (roll[1:-1] > roll[2:]))
    assert (peaks[1] - peaks[0]) / 1000.0 == pytest.approx(2 * math.pi / math.sqrt(396.0),
                                                           rel=1e-2)


def test_unstable_plant_is_refused() -> None:
    with pytest.raises(ConfigError, match='unstable'):
        RigSimulator(SimRigParams(), TransferFunction.from_coefficients([1.0], [1.0, -1.0, 4.0]))


def test_release_holds_then_lets_go(t0_si: TransferFunction) -> None:
    rig = RigSimulator(from_flat(SimRigParams, {'drop.hold_s': 0.5}), t0_si)
    start = rig.t_ns
    angle = rig.start_drop('release')
    held = run(rig, 0.499)
    assert np.all(held == angle) and not rig.drop_active
    assert rig.drop_start_ns == start + NS // 2
    free = run(rig, 1.0)
    assert rig.drop_active and free[-1] < angle
    # the free response after the hold is the zero-rate response from the angle
    ref = RigSimulator(from_flat(SimRigParams, {'drop.hold_s': 0.0}), t0_si)
    ref.start_drop('release')
    np.testing.assert_allclose(free[1:], run(ref, 1.0)[:-1], atol=1e-12)


def test_lvdt_voltages_give_back_the_roll(t0_si: TransferFunction) -> None:
    p = from_flat(SimRigParams, {'lvdt.noise_std_v': 0.0, 'drop.hold_s': 0.0})
    rig = RigSimulator(p, t0_si)
    rig.start_drop('release')
    out = rig.outputs()
    sens = p.lvdt.sensitivity_v_per_m
    roll = roll_from_displacements(out.lvdt_left_v / sens, out.lvdt_right_v / sens,
                                   p.lvdt.lever_arm_m)
    assert roll == pytest.approx(math.radians(4.56), rel=1e-12)
    assert out.lvdt_left_v > 0 > out.lvdt_right_v     # positive roll lifts the left side


def test_lvdt_noise_level_and_faults(t0_si: TransferFunction) -> None:
    rig = RigSimulator(SimRigParams(), t0_si)
    volts = np.array([rig.outputs().lvdt_left_v for _ in range(4000)])
    assert np.std(volts) == pytest.approx(0.01, rel=0.05)
    rig.set_faults(LvdtFaultParams(mode='stuck'), LvdtFaultParams(mode='dropout'))
    outs = [rig.outputs() for _ in range(5)]
    assert len({o.lvdt_left_v for o in outs}) == 1
    assert all(o.lvdt_right_v is None for o in outs)
    rig.set_faults(LvdtFaultParams(mode='nan'), LvdtFaultParams(mode='out_of_stroke'))
    out = rig.outputs()
    assert math.isnan(out.lvdt_left_v) and out.lvdt_right_v == rig.params.lvdt.rail_v
    rig.set_faults(LvdtFaultParams(mode='spike', spike_probability=1.0, spike_v=3.0),
                   LvdtFaultParams())
    assert abs(rig.outputs().lvdt_left_v) > 2.9


def test_pressures_follow_roll_and_actuator(t0_si: TransferFunction) -> None:
    p = SimRigParams()
    rig = RigSimulator(p, t0_si)
    out = rig.outputs()
    assert out.p1_pa == out.p2_pa == p.circuit.precharge_pa
    rig.start_drop('release')
    out = rig.outputs()
    dp = p.circuit.roll_pressure_pa_per_rad * out.roll_rad
    assert out.p1_pa - out.p2_pa == pytest.approx(dp)


def test_settling_band_definitions() -> None:
    from his_control.core.metrics import settling_time
    t = np.linspace(0.0, 10.0, 10001)
    decay = np.exp(-t)                       # |y - 0| <= 0.02 from t = ln 50 = 3.912 s
    m = response_metrics(t, decay, final=0.0)
    assert m.settling_time_s == pytest.approx(math.log(50.0), abs=2e-3)
    # a controlled response that returns to zero: 2 % of its own peak, not of |0 - 0|
    bump = 3.0 * t * np.exp(1.0 - t)         # peak 3 at t = 1
    m = response_metrics(t, bump, final=0.0, initial=0.0)
    assert m.peak == pytest.approx(3.0, rel=1e-6)
    expected = t[np.flatnonzero(bump > 0.06)[-1] + 1]
    assert m.settling_time_s == pytest.approx(float(expected))
    # a common absolute band
    m = response_metrics(t, decay, final=0.0, band_abs=0.1)
    assert m.settling_time_s == pytest.approx(math.log(10.0), abs=2e-3)
    assert settling_time(t, np.ones_like(t), 0.0, 1.0) is None   # never settles: None


def test_the_crane_lets_go_when_told(t0_si: TransferFunction) -> None:
    rig = RigSimulator(from_flat(SimRigParams, {'drop.hold_s': 60.0}), t0_si)
    assert not rig.let_go()                      # nothing held
    angle = rig.start_drop('release')
    held = run(rig, 0.2)
    assert np.all(held == angle) and not rig.drop_active
    assert rig.let_go() and rig.drop_active and rig.drop_start_ns == rig.t_ns
    assert not rig.let_go()                      # let go once
    free = run(rig, 0.5)
    assert free[-1] < angle
