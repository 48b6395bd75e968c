"""The 8-state half-car (paper eq. 1-5) as the rig's second plant, and what FVI captures of it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from his_control.analysis.fvi_report import fit_points
from his_control.core.fvi import FviParams, FviSession
from his_control.core.actuator import rig_state_space
from his_control.core.errors import ConfigError
from his_control.core.lti import TransferFunction, simulate, ss_freqresp, ss_to_tf
from his_control.core.metrics import response_metrics
from his_control.core.model_io import load_model
from his_control.core.params import from_flat
from his_control.resources import config_path
from his_control.sim.fvi_harness import run_on_rig
from his_control.sim.half_car import (HalfCarParams, damping_matrix, mass_matrix, modes,
                                      release_state, roll_moment_plant,
                                      roll_stiffness_nm_per_rad, state_space, stiffness_matrix)
from his_control.sim.rig import RigSimulator, SimRigParams

T0_WN_HZ = math.sqrt(176.7) / (2 * math.pi)      # 2.1156 Hz
T0_ZETA = 1.547 / (2 * math.sqrt(176.7))         # 0.0582
T0_DC_RAD_PER_NM = math.radians(10630 / 176.7) / 1000.0   # 60.16 deg/(kN*m)


def half_car_rig(**overrides: object) -> RigSimulator:
    return RigSimulator(from_flat(SimRigParams, {'plant': 'half_car', **overrides}), None)


def run(rig: RigSimulator, seconds: float) -> np.ndarray:
    out = []
    for _ in range(int(round(seconds * 1000))):
        rig.step()
        out.append(rig.roll_rad())
    return np.array(out)


def test_matrices_are_consistent_and_match_t0_where_chosen() -> None:
    p = HalfCarParams()
    for m in (mass_matrix(p), stiffness_matrix(p), damping_matrix(p)):
        np.testing.assert_array_equal(m, m.T)
        assert np.all(np.linalg.eigvalsh(m) > 0.0)
    # The body block of M^ holds m_s and I: a pure roll q = [0, 0, a, -a] has I phi'^2/2.
    qr = np.array([0.0, 0.0, 0.5, -0.5])
    assert qr @ mass_matrix(p) @ qr == pytest.approx(p.roll_inertia_kg_m2)
    ss = roll_moment_plant(p)
    assert ss.A.shape == (8, 8) and ss.B.shape == (8, 1) and ss.C.shape == (1, 8)
    # static roll gain -C A^-1 B = 1/K (springs + HIS in series with tyres): 952 N*m/rad
    dc = float((-ss.C @ np.linalg.solve(ss.A, ss.B))[0, 0])
    assert dc == pytest.approx(1.0 / roll_stiffness_nm_per_rad(p), rel=1e-12)
    assert dc == pytest.approx(T0_DC_RAD_PER_NM, rel=2e-3)
    # modes: heave 1.31 Hz, roll 2.115 Hz (T0's 2.116 Hz, damping 0.058), wheel hop 14.7-14.8
    (f_h, _), (f_r, z_r), (f_w1, _), (f_w2, _) = modes(ss.A)
    assert f_h == pytest.approx(1.313, abs=1e-3)
    assert f_r == pytest.approx(T0_WN_HZ, rel=1e-3) and z_r == pytest.approx(T0_ZETA, rel=0.01)
    assert 14.0 < f_w1 < f_w2 < 15.5
    # the transfer function realises the same FRF; heave is not excited by a roll moment
    w = np.logspace(-1, 2, 50) * 2 * np.pi
    np.testing.assert_allclose(ss_to_tf(ss).freqresp(w), ss_freqresp(ss, w), rtol=1e-8)
    _, xs = simulate(ss, np.ones(3000), 1e-3)
    np.testing.assert_allclose(xs[:, 2] + xs[:, 3], 0.0, atol=1e-15)
    # the full eq. 1-4 model: the roll moment is input 3, the HIS moment (input 4) opposes it
    full = state_space(p)
    assert full.B.shape == (8, 4)
    np.testing.assert_allclose(full.B[:, 2], ss.B[:, 0])
    dc_his = float((-full.C @ np.linalg.solve(full.A, full.B[:, 3:4]))[0, 0])
    assert dc_his == pytest.approx(-(2 * 0.25 * 1400.0 + 290.0) ** -1, rel=1e-9)


def test_drop_tests_on_the_half_car() -> None:
    # step: the moment is sized for the 4.56 deg passive peak, as with T0 (41.4 N*m here)
    rig = half_car_rig(**{'drop.mode': 'step'})
    assert rig.plant_states().shape == (8,) and rig.plant_si.order == 8
    moment = rig.start_drop()
    assert moment == pytest.approx(41.36, abs=0.01)
    roll = run(rig, 10.0)
    t = np.arange(1, roll.size + 1) / 1000.0
    m = response_metrics(t, roll, final=moment / roll_stiffness_nm_per_rad(HalfCarParams()))
    assert math.degrees(m.peak) == pytest.approx(4.56, abs=1e-3)
    assert m.settling_time_s == pytest.approx(5.0, abs=0.1)     # measured 5.002 s
    # release from 4.56 deg after a hold: held exactly, then free; settles in 5.0 s like T0
    rig = half_car_rig(**{'drop.mode': 'release', 'drop.hold_s': 0.2})
    angle = rig.start_drop()
    held = run(rig, 0.199)
    assert np.allclose(held, angle, rtol=1e-12) and not rig.drop_active
    np.testing.assert_allclose(rig.plant_states(), release_state(HalfCarParams(), angle))
    free = run(rig, 10.0)
    m = response_metrics(np.arange(1, free.size + 1) / 1000.0, free, final=0.0)
    assert m.peak == pytest.approx(angle, rel=1e-3)
    assert m.settling_time_s == pytest.approx(5.0, abs=0.1)     # measured 4.998 s
    # roll rate (from C A x) agrees with the derivative of the roll; LVDTs and pressures follow
    rig = half_car_rig(**{'lvdt.noise_std_v': 0.0})
    rig.start_drop('step')
    run(rig, 0.3)
    out0 = rig.outputs()
    rig.step()
    out1 = rig.outputs()
    assert (out1.roll_rad - out0.roll_rad) / 1e-3 == pytest.approx(
        0.5 * (out0.roll_rate_rad_s + out1.roll_rate_rad_s), rel=1e-4)
    assert out1.lvdt_left_v > 0 > out1.lvdt_right_v
    assert out1.p1_pa > out1.p2_pa


@pytest.mark.parametrize('excitation,rig_s_max', [('stepped', 500.0), ('multisine', 60.0)])
def test_fvi_identifies_the_roll_mode_of_the_half_car(excitation: str,
                                                      rig_s_max: float) -> None:
    params = from_flat(FviParams, {'excitation': excitation})
    rig = half_car_rig()
    session = FviSession(params)
    rig_s = run_on_rig(session, rig)
    assert session.state == 'done', session.reason
    assert rig_s < rig_s_max
    fit = fit_points(session.points, params.fit)
    exact = roll_moment_plant(HalfCarParams())
    (pole,) = fit.poles()
    (_, (f_roll, z_roll), (f_hop, _), _) = modes(exact.A)
    # what it captures: the roll mode (measured 0.003 % in frequency, 0.2 % in damping)
    assert pole.natural_frequency_hz == pytest.approx(f_roll, rel=0.02)
    assert pole.natural_frequency_hz == pytest.approx(f_roll, rel=1e-3)
    assert pole.damping == pytest.approx(z_roll, rel=0.02)
    assert fit.tf.dc_gain() == pytest.approx(1.0 / roll_stiffness_nm_per_rad(HalfCarParams()),
                                             rel=1e-3)           # measured 0.01-0.02 %
    # the zero: the physical model has relative degree 2, so the fitted zero runs away
    # (|z| > 7e4 rad/s, measured): T0's zero at +109 rad/s is not from this mechanics.
    (zero,) = fit.tf.zeros()
    assert abs(zero) > 1e4
    # the fit against the exact 8-state FRF over the FVI band: measured 0.16-0.22 % max
    w = np.logspace(-1, 1, 200) * 2 * np.pi
    err = np.abs(fit.tf.freqresp(w) / ss_freqresp(exact, w) - 1)
    assert np.max(err) < 0.01
    # what it misses: the wheel-hop modes (14.7, 14.8 Hz): a 1.1 % ripple in the roll there
    w_hi = np.logspace(1, math.log10(30.0), 200) * 2 * np.pi
    err_hi = np.abs(fit.tf.freqresp(w_hi) / ss_freqresp(exact, w_hi) - 1)
    f_worst = w_hi[np.argmax(err_hi)] / (2 * np.pi)
    assert f_worst == pytest.approx(f_hop, rel=0.03)
    assert 0.005 < np.max(err_hi) < 0.03


def test_default_plant_is_the_transfer_function_unchanged() -> None:
    p = SimRigParams()
    assert p.plant == 'transfer_function'
    t0 = load_model(config_path('models/paper_t0.yaml')).si()
    rig = RigSimulator(p, t0)
    assert rig.plant_si is t0 and rig.plant_states().shape == (2,)
    ref = rig_state_space(t0, p.actuator)
    for a, b in ((rig.ss.A, ref.A), (rig.ss.B, ref.B), (rig.ss.C, ref.C), (rig.ss.D, ref.D)):
        np.testing.assert_array_equal(a, b)


def test_plant_choice_is_validated() -> None:
    with pytest.raises(ConfigError, match='must be one of transfer_function, half_car'):
        from_flat(SimRigParams, {'plant': 'quarter_car'})
    with pytest.raises(ConfigError, match='model file'):
        RigSimulator(SimRigParams(), None)
    with pytest.raises(ConfigError, match='greater than 0'):
        from_flat(SimRigParams, {'half_car.roll_inertia_kg_m2': 0.0})
    unused = TransferFunction.from_coefficients([1.0], [1.0, 1.0, 1.0])
    assert half_car_rig().plant_si.order == 8
    assert RigSimulator(from_flat(SimRigParams, {'plant': 'half_car'}), unused).plant_si != unused
