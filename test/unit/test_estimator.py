"""The Kalman roll estimator (core, no ROS): filterpy cross-checks, invariants, gating, the jump
test, timeouts, and the simulated rig's drop test against ground truth at 200, 500 and
1000 Hz, open and closed loop."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg
from filterpy.kalman import KalmanFilter

from his_control.core.units import NS
from his_control.core.closed_loop import ChainParams, drop_result
from his_control.core.controller import LqrControllerParams
from his_control.core.errors import ConfigError, SampleError
from his_control.core.estimation import (RollEstimate, RollEstimator, RollEstimatorParams,
                                         RollKalmanFilter, check_live_change)
from his_control.core.lti import TransferFunction, observability_form, zoh
from his_control.core.lvdt.geometry import displacements
from his_control.core.lvdt.params import LvdtDriverParams
from his_control.core.model_io import load_model
from his_control.core.params import from_flat
from his_control.resources import config_path
from his_control.sim.drop_test import simulate_drop
from his_control.sim.rig import RigSimulator, SimRigParams

MS = 1_000_000


@pytest.fixture(scope='module')
def plant() -> TransferFunction:
    return load_model(config_path('models/paper_t0.yaml')).si()


def assert_finite(est: RollEstimate) -> None:
    numbers = [est.roll_rad, est.roll_rate_rad_s, est.disturbance_nm, est.innovation_rad,
               est.nis, *est.x, *est.P.ravel(), *est.sigma]
    if est.measured_roll_rad is not None:
        numbers.append(est.measured_roll_rad)
    assert np.all(np.isfinite(numbers)), est


def converge_still(f: RollKalmanFilter, rng: np.random.Generator, n: int = 200,
                   t0_ns: int = NS, period_ns: int = 5 * MS) -> int:
    """Feed ``n`` measurements of a rig at rest (noise only), 200 Hz by default; the last
    stamp."""
    sigma = f.params.measurement_noise_rad
    t = t0_ns
    for _ in range(n):
        t += period_ns
        f.update(t, float(rng.normal(0.0, sigma)))
    return t


# --- parameters -----------------------------------------------------------------------------

def test_default_parameters_follow_the_rig() -> None:
    p = RollEstimatorParams()
    rig = SimRigParams()
    noise_m = rig.lvdt.noise_std_v / rig.lvdt.sensitivity_v_per_m
    assert p.measurement_noise_rad == pytest.approx(
        math.sqrt(2.0) * noise_m / (2.0 * rig.lvdt.lever_arm_m), rel=1e-12)
    assert p.lever_arm_m == rig.lvdt.lever_arm_m
    assert p.moment_gain_nm_per_m == rig.actuator.moment_gain_nm_per_m
    assert p.lead_m_per_rev == rig.actuator.lead_m_per_rev


def test_invalid_parameters_are_refused_with_a_reason() -> None:
    with pytest.raises(ConfigError, match='must exceed'):
        RollEstimatorParams(measurement_timeout_s=0.5, invalid_timeout_s=0.2)
    with pytest.raises(ConfigError, match='measurement_noise_rad'):
        RollEstimatorParams(measurement_noise_rad=0.0)
    with pytest.raises(ConfigError, match='piston_speed_source'):
        RollEstimatorParams(piston_speed_source='guess')
    with pytest.raises(ConfigError, match='jump_confirm_s.*shorter'):
        RollEstimatorParams(jump_window_s=0.02, jump_confirm_s=0.025)
    RollEstimatorParams(jump_window_s=0.0, jump_confirm_s=0.025)   # jump test off: no matter
    old = RollEstimatorParams()
    with pytest.raises(ConfigError, match='model_file.*restart'):
        check_live_change(old, replace(old, model_file='models/other.yaml'))
    with pytest.raises(ConfigError, match='estimate_disturbance'):
        check_live_change(old, replace(old, estimate_disturbance=False))
    check_live_change(old, replace(old, gate_sigma=3.0, measurement_noise_rad=1e-3))


def test_live_change_takes_effect(plant: TransferFunction) -> None:
    est = RollEstimator(RollEstimatorParams(), plant)
    q_before = est.filter.discretise(5 * MS)[2].copy()
    est.set_params(replace(est.params, measurement_noise_rad=2e-3, process_noise_nm_sqrt_s=3.0,
                           pair_tolerance_s=0.004))
    assert est.filter.R[0, 0] == pytest.approx(4e-6)
    assert est.pairer.tolerance_ns == 4 * MS
    assert not np.allclose(est.filter.discretise(5 * MS)[2], q_before)   # cache dropped
    with pytest.raises(ConfigError):
        est.set_params(replace(est.params, lever_arm_m=0.6))
    assert est.params.lever_arm_m == 0.5


# --- filterpy cross-check -------------------------------------------------------------------

def test_filter_agrees_with_a_plain_filterpy_loop(plant: TransferFunction) -> None:
    params = RollEstimatorParams(piston_speed_source='none')
    f = RollKalmanFilter(params, plant)
    # The model written out here, independently of the estimator's own matrices.
    ss = observability_form(plant)
    A = np.zeros((3, 3))
    A[:2, :2] = ss.A
    A[:2, 2] = ss.B[:, 0]
    B = np.zeros((3, 1))
    B[:2, 0] = ss.B[:, 0]
    H = np.array([[1.0, 0.0, ss.D[0, 0]]])
    R = np.array([[params.measurement_noise_rad ** 2]])
    Qc = np.zeros((3, 3))
    Qc[:2, :2] = np.outer(ss.B[:, 0], ss.B[:, 0]) * params.process_noise_nm_sqrt_s ** 2
    Qc[2, 2] = params.disturbance_random_walk_nm_per_sqrt_s ** 2

    def q_direct(dt: float) -> np.ndarray:
        block = np.zeros((6, 6))
        block[:3, :3] = -A
        block[:3, 3:] = Qc
        block[3:, 3:] = A.T
        e = scipy.linalg.expm(block * dt)
        return e[3:, 3:].T @ e[:3, 3:]

    kf = KalmanFilter(dim_x=3, dim_z=1, dim_u=1)
    kf.x = np.zeros((3, 1))
    kf.P = np.diag([params.initial_roll_sigma_rad ** 2, params.initial_rate_sigma_rad_s ** 2,
                    params.initial_disturbance_sigma_nm ** 2])
    g = params.moment_gain_nm_per_m
    rng = np.random.default_rng(20240611)
    x_true = np.array([0.01, 0.0, 5.0])
    t, piston_prev = NS, 0.0
    for k in range(400):
        dt_ns = int(rng.integers(3 * MS, 8 * MS))
        t += dt_ns
        piston = 0.01 * math.sin(0.7 * k * 0.005)
        f.piston.offer_state(t, piston)
        F, G = zoh(A, B, dt_ns / NS)
        Q = q_direct(dt_ns / NS)
        u = -g * 0.5 * (piston_prev + piston)   # the known moment, trapezoid over the step
        x_true = F @ x_true + G[:, 0] * u + rng.multivariate_normal(np.zeros(3), Q,
                                                                    method='eigh')
        z = float(H[0] @ x_true + rng.normal(0.0, params.measurement_noise_rad))
        if k > 0:
            kf.predict(u=np.array([[u]]), B=G, F=F, Q=Q)
        kf.update(np.array([[z]]), R=R, H=H)
        est = f.update(t, z)
        scale = np.sqrt(np.diag(kf.P))
        np.testing.assert_allclose(est.x, kf.x[:, 0], rtol=1e-9, atol=1e-9 * scale.min())
        np.testing.assert_array_less(np.abs(est.P - kf.P), 1e-9 * np.outer(scale, scale))
        piston_prev = piston
    assert f.stats.outliers == 0 and f.stats.jumps == 0 and f.stats.total_resets == 0


# --- invariants -----------------------------------------------------------------------------

def test_covariance_stays_symmetric_positive_semidefinite(plant: TransferFunction) -> None:
    """Property: random dt, gaps (with predictions), spikes and a moving piston."""
    f = RollKalmanFilter(RollEstimatorParams(), plant)
    rng = np.random.default_rng(314159)
    t = NS
    outputs = []
    for _ in range(2000):
        if rng.random() < 0.01:   # a gap, predicted across at 100 Hz, sometimes past invalid
            gap = int(rng.uniform(0.06, 0.8) * NS)
            for tick in range(t + 10 * MS, t + gap, 10 * MS):
                outputs.append(f.predict_only(tick))
            t += gap
        t += int(rng.integers(1 * MS, 30 * MS))
        f.piston.offer_state(t, float(np.clip(rng.normal(0.0, 0.02), -0.04, 0.04)),
                             float(rng.normal(0.0, 0.05)))
        z = 0.03 * math.sin(2.0 * math.pi * 1.3 * t / NS) + rng.normal(0.0, 1.4e-4)
        if rng.random() < 0.02:
            z += rng.choice([-1.0, 1.0]) * rng.uniform(0.005, 0.05)
        outputs.append(f.update(t, z))
    # The run did exercise them, and jumps' replays too.
    assert f.stats.outliers > 0 and f.stats.resets['stale'] > 0 and f.stats.jumps > 0
    for est in outputs:
        assert est is not None
        assert_finite(est)
        assert np.array_equal(est.P, est.P.T)
        d = np.sqrt(np.diag(est.P))
        assert np.all(d > 0.0)
        corr = est.P / np.outer(d, d)
        assert np.linalg.eigvalsh(corr).min() >= -1e-9


@pytest.mark.filterwarnings('ignore:invalid value encountered:RuntimeWarning')
def test_non_finite_filter_resets_and_flags_invalid(plant: TransferFunction) -> None:
    f = RollKalmanFilter(RollEstimatorParams(), plant)
    t = converge_still(f, np.random.default_rng(5))
    f.kf.x[1, 0] = math.nan   # as if the numerics broke
    est = f.update(t + 5 * MS, 1e-4)
    assert_finite(est)
    assert not est.valid and f.stats.resets['numeric'] == 1
    t = converge_still(f, np.random.default_rng(6), t0_ns=t + 5 * MS)
    f.kf.P[0, 0] = math.inf
    f._post = (f.kf.x.copy(), f.kf.P.copy())
    est = f.predict_only(t + 200 * MS)
    assert est is not None
    assert_finite(est)
    assert not est.valid and f.stats.resets['numeric'] == 2


def test_faulty_but_finite_inputs_never_give_a_non_finite_output(
        plant: TransferFunction) -> None:
    est = RollEstimator(RollEstimatorParams(), plant)
    rng = np.random.default_rng(99)
    out: list[RollEstimate] = []
    refused = 0
    t = NS
    for _ in range(4000):
        kind = rng.integers(0, 10)
        t += int(rng.integers(0, 12 * MS))
        stamp = t
        if kind == 0:
            stamp = t - int(rng.integers(0, 3 * NS))   # back in time (a looping bag)
        z = float(rng.normal(0.0, 1e-3))
        if kind == 1:
            z = float(rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-3, 3))   # absurd
        for side in (('left',) if kind == 2 else ('left', 'right')):
            try:
                out += est.offer_displacement(side, stamp, z if side == 'left' else -z)
            except SampleError:
                refused += 1
        try:
            est.offer_actuator_state(stamp, float(rng.normal(0.0, 0.05 if kind != 3 else 5.0)),
                                     float(rng.normal(0.0, 1.0)))
        except SampleError:
            refused += 1
        est.offer_motor_command(float(rng.normal(0.0, 300.0)))
        if kind == 4:
            tick = est.tick(t + int(rng.integers(0, 2 * NS)))
            if tick is not None:
                out.append(tick)
    assert len(out) > 1000 and refused > 100
    assert est.filter.stats.total_resets > 10
    for e in out:
        assert_finite(e)


# --- gating ---------------------------------------------------------------------------------

def test_gate_rejects_a_50_sigma_jump_and_keeps_a_normal_one(plant: TransferFunction) -> None:
    f = RollKalmanFilter(RollEstimatorParams(), plant)
    rng = np.random.default_rng(11)
    t = converge_still(f, rng) + 5 * MS
    prior = f.predict_only(t)            # the prediction, not fused: S = P11 + R
    assert prior is not None
    s = prior.P[0, 0] + f.R[0, 0]
    est = f.update(t, prior.roll_rad + 50.0 * math.sqrt(s))
    assert not est.accepted and est.nis == pytest.approx(2500.0, rel=1e-9)
    assert f.stats.outliers == 1
    assert est.roll_rad == pytest.approx(prior.roll_rad, abs=1e-15)   # not used
    np.testing.assert_array_equal(est.P, prior.P)
    t += 5 * MS
    prior = f.predict_only(t)
    assert prior is not None
    s = prior.P[0, 0] + f.R[0, 0]
    est = f.update(t, prior.roll_rad + 1.0 * math.sqrt(s))
    assert est.accepted and est.nis == pytest.approx(1.0, rel=1e-9)
    assert est.roll_rad != pytest.approx(prior.roll_rad, abs=1e-9)
    assert f.stats.outliers == 1 and f.stats.jumps == 0


@pytest.mark.parametrize('rate_hz', [200, 500, 1000])
@pytest.mark.parametrize('burst', [1, 2, 3])
def test_spikes_and_short_bursts_are_not_taken_for_a_jump(plant: TransferFunction,
                                                          rate_hz: int, burst: int) -> None:
    """A spike like the rig's 2 V LVDT spike (0.02 rad), alone or 2-3 in a row, is refused
    at any sample rate, and the estimate does not follow it."""
    f = RollKalmanFilter(RollEstimatorParams(), plant)
    rng = np.random.default_rng(12)
    period = NS // rate_hz
    t = converge_still(f, rng, n=rate_hz, period_ns=period)
    for _ in range(burst):
        t += period
        est = f.update(t, 0.02)
        assert not est.accepted
    assert f.stats.jumps == 0 and f.stats.outliers == burst
    t = converge_still(f, rng, n=rate_hz // 10, t0_ns=t, period_ns=period)
    est = f.predict_only(t)
    assert est is not None and abs(est.roll_rad) < 5.0 * f.params.measurement_noise_rad
    assert f.stats.outliers == burst and f.stats.total_resets == 0


def test_a_lasting_step_of_the_measurement_restarts_the_filter(
        plant: TransferFunction) -> None:
    """A roll cannot step (a re-zeroed sensor): no jump of d explains it, so after
    outlier_timeout_s the filter restarts from the measurements and follows them."""
    f = RollKalmanFilter(RollEstimatorParams(), plant)
    rng = np.random.default_rng(13)
    t = converge_still(f, rng)
    sigma = f.params.measurement_noise_rad
    for _ in range(60):   # steps by 0.01 rad (70 sigma) and stays
        t += 5 * MS
        est = f.update(t, 0.01 + rng.normal(0.0, sigma))
    assert f.stats.jumps == 0 and f.stats.resets['outliers'] == 1
    assert est.valid and est.roll_rad == pytest.approx(0.01, abs=5.0 * sigma)


def test_lasting_outliers_without_jumps_restart_the_filter(plant: TransferFunction) -> None:
    params = RollEstimatorParams(jump_window_s=0.0, outlier_timeout_s=0.1)
    f = RollKalmanFilter(params, plant)
    t = converge_still(f, np.random.default_rng(14))
    for k in range(20):   # 5 ms apart: the 20th comes 0.1 s after the last accepted one
        t += 5 * MS
        est = f.update(t, 0.05)
        assert est.accepted == (k == 19)
    assert f.stats.resets['outliers'] == 1 and f.stats.outliers == 20
    assert est.roll_rad == pytest.approx(0.05, abs=1e-4) and not est.valid


# --- time -----------------------------------------------------------------------------------

def test_backwards_time_resets_to_the_initial_state(plant: TransferFunction) -> None:
    f = RollKalmanFilter(RollEstimatorParams(), plant)
    t = converge_still(f, np.random.default_rng(21))
    assert f.update(t + 5 * MS, 0.0).valid
    est = f.update(t - NS, 0.003)
    fresh = RollKalmanFilter(RollEstimatorParams(), plant).update(t - NS, 0.003)
    assert f.stats.resets['time_jump'] == 1
    np.testing.assert_array_equal(est.x, fresh.x)
    np.testing.assert_array_equal(est.P, fresh.P)
    assert not est.valid


def test_predict_only_grows_the_covariance_then_flags_invalid(plant: TransferFunction) -> None:
    p = RollEstimatorParams()
    est = RollEstimator(p, plant)
    twin = RollEstimator(p, plant)
    rng = np.random.default_rng(22)
    t = NS
    a = p.lever_arm_m
    for _ in range(100):
        t += 5 * MS
        zl, zr = displacements(0.01 + rng.normal(0.0, 1e-4), a)
        for e in (est, twin):
            e.offer_displacement('left', t, zl)
            last = e.offer_displacement('right', t, zr)[-1]
    assert last.valid and est.status(t) == 'tracking'
    assert est.tick(t + int(p.measurement_timeout_s * NS)) is None   # not timed out yet
    preds = []
    for tick in range(t + 60 * MS, t + 900 * MS, 10 * MS):
        preds.append(est.tick(tick))
    assert all(pr is not None and pr.predict_only for pr in preds)
    var_d = [pr.P[2, 2] for pr in preds]
    assert all(b > a_ for a_, b in zip(var_d, var_d[1:]))   # d random walk: strictly grows
    assert preds[-1].P[0, 0] > 10.0 * last.P[0, 0]
    ages = [(pr.t_ns - t) / NS for pr in preds]
    for age, pr in zip(ages, preds):
        assert pr.valid == (age <= p.invalid_timeout_s)
        assert_finite(pr)
    assert est.status(preds[-1].t_ns) == 'invalid'
    assert est.status(t + 100 * MS) == 'predicting'
    # The predictions never touch the posterior: a measurement inside invalid_timeout_s is
    # fused exactly as without them.
    t_back = t + 300 * MS
    zl, zr = displacements(0.01, a)
    est.filter.stats.resets['stale'] = 0
    got = [e.offer_displacement('left', t_back, zl) + e.offer_displacement('right', t_back, zr)
           for e in (est, twin)]
    np.testing.assert_array_equal(got[0][0].x, got[1][0].x)
    np.testing.assert_array_equal(got[0][0].P, got[1][0].P)


def test_a_measurement_after_the_invalid_timeout_restarts(plant: TransferFunction) -> None:
    f = RollKalmanFilter(RollEstimatorParams(), plant)
    t = converge_still(f, np.random.default_rng(23))
    est = f.update(t + int(0.6 * NS), 0.0)
    assert f.stats.resets['stale'] == 1 and not est.valid


# --- on the simulated rig -------------------------------------------------------------------

def run_rig(plant: TransferFunction, params: RollEstimatorParams, seconds: float,
            drop_at_s: float | None = None, command=None, actuator_states: bool = True,
            seed: int = 1, rate_hz: float = 200.0,
            spikes: tuple[float, int] | None = None) -> dict[str, np.ndarray]:
    """The rig (default parameters, LVDT seed ``seed``) feeding the estimator at ``rate_hz``.

    ``spikes`` (t_s, n): n samples in a row from t_s read 0.02 rad too much (10 mm on each
    LVDT, in opposite directions: as much as one 2 V spike). Besides the traces: the
    counters, and whether every estimate was finite with a symmetric positive semi-definite
    covariance.
    """
    sp = SimRigParams()
    sp = replace(sp, lvdt=replace(sp.lvdt, seed=seed), publish_rate_hz=rate_hz,
                 physics_rate_hz=rate_hz * math.ceil(1000.0 / rate_hz))
    rig = RigSimulator(sp, plant)
    rig.t_ns = NS
    est = RollEstimator(params, plant)
    lv = sp.lvdt
    rows = []
    sound = True
    for k in range(int(seconds * sp.publish_rate_hz)):
        if drop_at_s is not None and k == int(drop_at_s * sp.publish_rate_hz):
            rig.start_drop('step')
        for _ in range(sp.steps_per_publish):
            if command is not None:
                rig.offer_command(command(rig.t_ns / NS), rig.t_ns)
            rig.step(1)
        out = rig.outputs()
        spike_m = 0.0
        if spikes is not None and 0 <= k - int(spikes[0] * rate_hz) < spikes[1]:
            spike_m = 0.02 * lv.lever_arm_m
        if actuator_states:
            est.offer_actuator_state(out.t_ns, out.piston_m, out.piston_speed_m_s)
        est.offer_displacement('left', out.t_ns, (out.lvdt_left_v - lv.offset_v) /
                               lv.sensitivity_v_per_m + spike_m)
        (e,) = est.offer_displacement('right', out.t_ns, (out.lvdt_right_v - lv.offset_v) /
                                      lv.sensitivity_v_per_m - spike_m)
        sigma = e.sigma
        sound = sound and bool(np.all(np.isfinite(e.x)) and np.array_equal(e.P, e.P.T)
                               and np.all(sigma > 0.0) and np.linalg.eigvalsh(
                                   e.P / np.outer(sigma, sigma)).min() >= -1e-9)
        rows.append(((out.t_ns - NS) / NS, out.roll_rad, out.roll_rate_rad_s, e.measured_roll_rad,
                     e.roll_rad, e.roll_rate_rad_s, e.disturbance_nm, e.valid,
                     out.his_moment_nm))
    a = np.array(rows, dtype=float)
    names = ('t', 'roll', 'rate', 'measured', 'filtered', 'filtered_rate', 'd', 'valid', 'his')
    res = {n: a[:, i] for i, n in enumerate(names)}
    res['drop_nm'] = np.array(rig.drop_moment_nm)
    res['jumps'] = np.array(est.filter.stats.jumps)
    res['outliers'] = np.array(est.filter.stats.outliers)
    res['resets'] = np.array(est.filter.stats.total_resets)
    res['sound'] = np.array(sound)
    return res


@pytest.mark.parametrize('seed', [1, 2])
def test_drop_test_filtered_roll_beats_the_raw_measurement(plant: TransferFunction,
                                                           seed: int) -> None:
    r = run_rig(plant, RollEstimatorParams(), 6.0, drop_at_s=1.0, seed=seed)
    warm = slice(100, None)   # from 0.5 s: after the warm-up
    err_raw = np.sqrt(np.mean((r['measured'] - r['roll'])[warm] ** 2))
    err_filt = np.sqrt(np.mean((r['filtered'] - r['roll'])[warm] ** 2))
    assert err_raw == pytest.approx(RollEstimatorParams().measurement_noise_rad, rel=0.1)
    assert err_filt < 0.85 * err_raw
    # Roll rate: far better than differencing the measurement.
    fd = np.diff(r['measured']) / np.diff(r['t'])
    err_fd = np.sqrt(np.mean((fd - r['rate'][1:])[warm] ** 2))
    err_rate = np.sqrt(np.mean((r['filtered_rate'] - r['rate'])[warm] ** 2))
    assert err_rate < 0.3 * err_fd
    # The disturbance estimate converges to the applied step.
    tail = r['t'] > r['t'][-1] - 2.0
    assert np.mean(r['d'][tail]) == pytest.approx(float(r['drop_nm']), rel=0.03)
    assert np.mean(r['d'][(r['t'] > 1.5) & (r['t'] < 1.95)]) > 0.9 * float(r['drop_nm'])
    assert np.all(r['valid'][10:] == 1.0)
    assert int(r['jumps']) == 1 and int(r['resets']) == 0   # the drop, seen as one jump


@pytest.mark.parametrize('rate_hz', [200.0, 500.0, 1000.0])
def test_a_drop_is_tracked_at_any_sample_rate(plant: TransferFunction, rate_hz: float) -> None:
    """The drop (41 N*m step of d) is found as a jump from its onset at any sample rate: the
    estimate stays within 0.1 deg of the truth from 50 ms after the drop, always valid."""
    r = run_rig(plant, RollEstimatorParams(), 2.0, drop_at_s=1.0, rate_hz=rate_hz)
    err_deg = np.degrees(np.abs(r['filtered'] - r['roll']))
    assert err_deg[r['t'] >= 1.05].max() < 0.1
    assert np.all(r['valid'][r['t'] >= 0.5] == 1.0)
    assert int(r['resets']) == 0 and int(r['outliers']) == 0
    assert 1 <= int(r['jumps']) <= 2 and bool(r['sound'])


@pytest.mark.parametrize('rate_hz', [500.0, 1000.0])
def test_spikes_during_a_drop_are_refused(plant: TransferFunction, rate_hz: float) -> None:
    """Three 0.02 rad spikes in a row while the rig swings after the drop: refused, no jump."""
    r = run_rig(plant, RollEstimatorParams(), 1.6, drop_at_s=1.0, rate_hz=rate_hz,
                spikes=(1.3, 3))
    err_deg = np.degrees(np.abs(r['filtered'] - r['roll']))
    assert err_deg[r['t'] >= 1.05].max() < 0.1
    assert int(r['outliers']) == 3 and int(r['jumps']) == 1 and int(r['resets']) == 0
    assert np.all(r['valid'][r['t'] >= 0.5] == 1.0) and bool(r['sound'])


def aggressive_drop_peak_deg(plant: TransferFunction, rate_hz: float) -> float:
    """Roll peak (deg) of the step drop under the aggressive LQR, the chain at ``rate_hz``."""
    rig = replace(SimRigParams(), publish_rate_hz=rate_hz,
                  physics_rate_hz=rate_hz * math.ceil(1000.0 / rate_hz))
    chain = ChainParams(
        lvdt_left=LvdtDriverParams(side='left', sample_rate_hz=rate_hz),
        lvdt_right=LvdtDriverParams(side='right', sample_rate_hz=rate_hz),
        controller=from_flat(LqrControllerParams, {'mode': 'active',
                                                   'design.preset': 'aggressive'}))
    trace = simulate_drop(rig, plant, chain, plant, 'step', duration_s=1.0)
    return drop_result(trace, 'step').metrics.peak


@pytest.fixture(scope='module')
def aggressive_peak_200_hz(plant: TransferFunction) -> float:
    return aggressive_drop_peak_deg(plant, 200.0)


@pytest.mark.parametrize('rate_hz', [500.0, 1000.0])
def test_closed_loop_drop_peak_does_not_depend_on_the_sample_rate(
        plant: TransferFunction, aggressive_peak_200_hz: float, rate_hz: float) -> None:
    """The aggressive loop sees the drop as early at 500 and 1000 Hz as at 200 Hz."""
    assert aggressive_peak_200_hz < 0.6 * 4.56       # well below the passive peak
    peak = aggressive_drop_peak_deg(plant, rate_hz)
    assert peak == pytest.approx(aggressive_peak_200_hz, rel=0.1)


def test_jump_evidence_equals_the_likelihood_ratio_of_two_filters(
        plant: TransferFunction) -> None:
    """2 ln(Bayes factor) from the step signatures, against the innovations of two plain
    filterpy filters started at the onset's posterior, one with d widened, one without."""
    params = RollEstimatorParams(piston_speed_source='none', gate_sigma=1000.0,
                                 jump_sigma=1000.0, jump_window_s=1.0, jump_confirm_s=0.0)
    f = RollKalmanFilter(params, plant)
    rng = np.random.default_rng(31)
    t, x_true = NS, np.zeros(3)
    ests, meas = [], []
    for k in range(80):
        dt_ns = int(rng.integers(3 * MS, 8 * MS))
        t += dt_ns
        x_true = f.discretise(dt_ns)[0] @ x_true
        if k == 40:
            x_true[2] = 30.0                                # d steps by 30 N*m
        z = float(f.H[0] @ x_true + rng.normal(0.0, params.measurement_noise_rad))
        ests.append(f.update(t, z))
        meas.append((t, z))
    assert f.stats.jumps == 0 and f.stats.outliers == 0
    sigma_j = params.initial_disturbance_sigma_nm
    lbf2, _, _ = f.jump_bank.evidence(sigma_j)
    onsets = list(f.jump_bank.t_ns)

    def log_likelihood(start: RollEstimate, widen: bool) -> float:
        kf = KalmanFilter(dim_x=3, dim_z=1)
        kf.x = start.x.reshape(3, 1).copy()
        kf.P = start.P.copy()
        if widen:
            kf.P[2, 2] += sigma_j ** 2
        total, t_prev = 0.0, start.t_ns
        for t_k, z_k in meas:
            if t_k <= start.t_ns:
                continue
            F, _, Q = f.discretise(t_k - t_prev)
            kf.predict(F=F, Q=Q)
            y = z_k - float((f.H @ kf.x)[0, 0])
            s = float((f.H @ kf.P @ f.H.T)[0, 0]) + f.R[0, 0]
            total += -0.5 * (y * y / s + math.log(s))
            kf.update(np.array([[z_k]]), R=f.R, H=f.H)
            t_prev = t_k
        return total

    for j in (5, 30, 38, 45, 70):   # onsets long before, just before and after the step
        row = onsets.index(ests[j].t_ns)
        expected = 2.0 * (log_likelihood(ests[j], True) - log_likelihood(ests[j], False))
        assert lbf2[row] == pytest.approx(expected, rel=1e-6, abs=1e-6)
    assert max(lbf2) > 25.0          # and the step is seen as one


def test_the_actuator_moment_is_a_known_input(plant: TransferFunction) -> None:
    def command(t_s: float) -> float:   # the motor swings the piston +/- 12 mm
        return 30.0 if (t_s % 1.0) < 0.5 else -30.0

    with_input = run_rig(plant, RollEstimatorParams(), 4.0, command=command)
    without = run_rig(plant, RollEstimatorParams(), 4.0, command=command,
                      actuator_states=False)
    assert np.max(np.abs(with_input['his'])) > 10.0
    late = slice(200, None)
    d_with = np.sqrt(np.mean(with_input['d'][late] ** 2))
    d_without = np.sqrt(np.mean(without['d'][late] ** 2))
    assert d_with < 1.5                     # no disturbance applied: d stays near 0
    assert d_without > 5.0 * d_with         # without the input, d has to soak up g x_a
    err = np.sqrt(np.mean((with_input['filtered'] - with_input['roll'])[late] ** 2))
    err_raw = np.sqrt(np.mean((with_input['measured'] - with_input['roll'])[late] ** 2))
    assert err < err_raw


def test_without_disturbance_state(plant: TransferFunction) -> None:
    params = RollEstimatorParams(estimate_disturbance=False, process_noise_nm_sqrt_s=5.0)
    r = run_rig(plant, params, 3.0, drop_at_s=1.0)
    f = RollKalmanFilter(params, plant)
    assert f.state_names == ('x1', 'x2') and f.n_x == 2
    assert np.all(r['d'] == 0.0)
    err_raw = np.sqrt(np.mean((r['measured'] - r['roll'])[100:] ** 2))
    err_filt = np.sqrt(np.mean((r['filtered'] - r['roll'])[100:] ** 2))
    assert err_filt < err_raw
