"""FVI for a rig nobody has identified: ranging, refinement, the resonance's uncertainty, and
the one growing plan (no ROS; the simulated rig where a sweep runs)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from his_control.core.errors import ConfigError
from his_control.core.fvi import (PROBE, REFINE, FviParams, FviSession, RangingParams,
                                  Segment, Signal, build_plan, estimate_segment,
                                  fit_candidates, fit_frf, fitted, noise_per_sample,
                                  plan_from_json, plan_to_json, resonance, response_std,
                                  stepped_plan)
from his_control.core.fvi.ranging import line_amplitude
from his_control.core.fvi.resonance import resonance_parts
from his_control.core.lti import TransferFunction
from his_control.core.params import from_flat
from his_control.core.tf_fit import FitParams, fit_tf
from his_control.core.units import NS
from his_control.sim.fvi_harness import run_on_rig
from his_control.sim.fvi_unknown import plant, t0
from his_control.sim.rig import RigOutputs, RigSimulator, SimRigParams


def params(**values: object) -> FviParams:
    return from_flat(FviParams, values)


def test_defaults_leave_the_sweep_as_configured() -> None:
    # Ranging and refinement are off: the one stage is the plan build_plan makes.
    for excitation in ('stepped', 'multisine'):
        p = FviParams(excitation=excitation)
        s = FviSession(p)
        assert not p.ranging.enabled and not p.refine.enabled
        assert s.plan == build_plan(p) and s.planner.stage == 'sweep'
        assert all(seg.kind in ('sine', 'multisine') for seg in s.plan.segments)


@pytest.mark.parametrize('g, g_up, noise, want, why', [
    # 1 deg at 1e-3 rad/(N*m): 17.45 N*m, the target sets it.
    (1e-3, 1.2e-3, 1e-5, math.radians(1.0) / 1e-3, ''),
    # A noisy line: the target's 17.45 N*m gives 31 dB over 400 samples; 40 dB needs 30.
    (1e-3, 1.2e-3, 3e-3, 2 * 3e-3 * 100 / (1e-3 * 20), 'min_snr_db'),
    # A very weak line: the target wants 1745 N*m, max_amplitude_nm (50) caps it.
    (1e-5, 1.2e-5, 1e-7, 50.0, 'max_amplitude_nm'),
    # An uncertain resonance: |G| + 2u of 0.05 rad/(N*m) would roll 3 deg at 1.05 N*m.
    (0.01, 0.05, 1e-5, math.radians(3.0) / 0.05, 'roll_limit_deg'),
])
def test_line_amplitude_target_snr_and_limits(g: float, g_up: float, noise: float,
                                              want: float, why: str) -> None:
    r = RangingParams(enabled=True)      # 1 deg target, 40 dB, 50 N*m, margin 0.5
    a, bound = line_amplitude(g, g_up, noise, 400, r, roll_limit_deg=6.0)
    assert a == pytest.approx(want, rel=1e-9) and bound == why
    assert a <= r.max_amplitude_nm and a * g_up <= math.radians(3.0) * (1 + 1e-12)


def test_bad_ranging_parameters_are_refused() -> None:
    with pytest.raises(ConfigError, match='target_roll_deg=4.0 is beyond 3 deg'):
        params(**{'ranging.enabled': True, 'ranging.target_roll_deg': 4.0})
    with pytest.raises(ConfigError, match='exceeds ranging.max_amplitude_nm'):
        params(**{'ranging.enabled': True, 'ranging.probe_amplitude_nm': 60.0})
    with pytest.raises(ConfigError, match='probe is fitted with the sweep'):
        params(**{'ranging.enabled': True, 'ranging.probe_count': 2})
    # Off, the ranging parameters are not judged against the rest.
    params(**{'ranging.target_roll_deg': 4.0})


def test_noise_per_sample_recovers_the_roll_noise() -> None:
    # A sine through a static gain with white roll noise sigma: the points' uncertainties
    # give sigma back (the median over 40 windows within 3 %).
    p = FviParams(count=1, f_min_hz=2.0, f_max_hz=2.0, ramp_periods=0.0, settle_min_s=0.0,
                  settle_periods=0.0)
    (seg,) = stepped_plan(p).segments
    t = np.arange(seg.start_ns, seg.window_end_ns + 5_000_000, 5_000_000, dtype=np.int64)
    u = 5.0 * np.sin(2 * np.pi * seg.lines_hz[0] * (t - seg.window_start_ns) / NS)
    sigma = 2e-4
    points = []
    for seed in range(40):
        y = 1e-3 * u + sigma * np.random.default_rng(seed).standard_normal(t.size)
        points += estimate_segment(seg, 0, Signal('sampled', list(t), list(u)),
                                   Signal('sampled', list(t), list(y)))
    assert noise_per_sample(points) == pytest.approx(sigma, rel=0.03)


def _noisy_fits(true: TransferFunction, fp: FitParams, rel: float, n_seeds: int,
                f_hz: np.ndarray) -> list:
    w = 2 * np.pi * f_hz
    g = true.freqresp(w)
    std = rel * np.abs(g)
    fits = []
    for seed in range(n_seeds):
        rng = np.random.default_rng(seed)
        e = (rng.standard_normal(g.size) + 1j * rng.standard_normal(g.size)) / math.sqrt(2)
        fits.append(fit_tf(w, g + std * e, std, fp))
    return fits


def test_linearised_uncertainty_matches_the_spread_over_noise() -> None:
    # The Monte-Carlo the linearisation stands for: 300 fits of T0's response at 20 lines,
    # each with complex noise of 0.5 % of |G| (the points' stated u). The spread of the
    # fitted natural frequency, damping and response is what resonance() and
    # response_std() say (within 15 %), and the estimates are unbiased within it.
    true = t0()
    fits = _noisy_fits(true, FitParams(), 0.005, 300, np.geomspace(0.1, 10, 20))
    res = [resonance(f) for f in fits]
    wn = np.array([r.wn_rad_s for r in res])
    zeta = np.array([r.zeta for r in res])
    wn0 = math.sqrt(true.den[2])
    zeta0 = true.den[1] / (2 * wn0)
    assert np.std(wn) == pytest.approx(np.median([r.wn_std for r in res]), rel=0.15)
    assert np.std(zeta) == pytest.approx(np.median([r.zeta_std for r in res]), rel=0.15)
    assert abs(np.mean(wn) - wn0) < 3 * np.std(wn) / math.sqrt(len(wn))
    assert abs(np.mean(zeta) - zeta0) < 3 * np.std(zeta) / math.sqrt(len(zeta))
    for f in (0.3, 2.1, 8.0):
        w = np.array([2 * np.pi * f])
        spread = np.sqrt(np.mean([abs(x.tf.freqresp(w)[0] - true.freqresp(w)[0]) ** 2
                                  for x in fits]))
        stated = np.median([response_std(x, w)[0] for x in fits])
        assert spread == pytest.approx(stated, rel=0.15), f


def test_pole_pair_gradient_of_a_third_order_fit() -> None:
    # With three poles the resonance is the least damped pair: w_n, zeta and their gradients
    # (through dp/da = -p^k / A'(p)) match finite differences of the roots.
    true = TransferFunction.from_coefficients([0.05, 2.0], [1.0, 21.0, 220.0, 2000.0])
    fp = FitParams(num_order=1, den_order=3)
    (fit,) = _noisy_fits(true, fp, 1e-4, 1, np.geomspace(0.1, 10, 25))
    parts = resonance_parts(fit)
    assert parts is not None
    wn, zeta, g_wn, g_zeta = parts
    den = np.asarray(fit.tf.den, dtype=float)

    def pair(d: np.ndarray) -> tuple[float, float]:
        p = max((z for z in np.roots(d) if z.imag > 0), key=lambda z: z.imag)
        return abs(p), -p.real / abs(p)

    assert (wn, zeta) == pytest.approx(pair(den), rel=1e-12)
    m1 = len(fit.tf.num)
    for k in range(1, 4):
        step = 1e-6 * den[k]
        d = den.copy()
        d[k] += step
        up = pair(d)
        d[k] -= 2 * step
        down = pair(d)
        assert g_wn[m1 + k - 1] == pytest.approx((up[0] - down[0]) / (2 * step), rel=1e-5)
        assert g_zeta[m1 + k - 1] == pytest.approx((up[1] - down[1]) / (2 * step), rel=1e-5)


def test_a_probe_roll_beyond_the_limit_aborts_with_the_ramp() -> None:
    # A probe far too strong for the rig (20 N*m near T0's resonance: about 9 deg): the 3 deg
    # limit stops it during the probe, the moment ramps to zero, no sweep is planned.
    p = params(**{'count': 3, 'f_min_hz': 1.0, 'f_max_hz': 3.0, 'roll_limit_deg': 3.0,
                  'abort_ramp_s': 0.5, 'ranging.enabled': True, 'ranging.probe_count': 3,
                  'ranging.probe_amplitude_nm': 20.0, 'ranging.target_roll_deg': 0.5})
    session = FviSession(p)
    samples: list[RigOutputs] = []
    run_on_rig(session, RigSimulator(SimRigParams(), t0()), observer=samples.append,
               tail_s=3.0)
    assert session.state == 'aborted' and 'beyond the limit 3 deg' in session.reason
    assert all(seg.kind == PROBE for seg in session.plan.segments)
    abort = next(e for e in session.drain_events() if e.kind == 'abort')
    t = np.array([s.t_ns for s in samples])
    d = np.array([s.disturbance_nm for s in samples])
    before, after = t <= abort.t_ns, t > abort.t_ns + 0.5e9 + 5e6
    ramp = ~before & ~after
    assert np.max(np.abs(d[before])) > 5.0
    assert np.all(np.abs(np.diff(np.abs(d[ramp]))) < 20.0 * 0.005 / 0.5 + 1e-9)
    assert np.all(d[after] == 0.0)
    assert np.max(np.abs(np.degrees([s.roll_rad for s in samples]))) < 1.5 * 3.0


def test_ranged_moments_stay_within_the_maximum_and_the_roll_margin() -> None:
    # A stiff rig (0.2e-3 rad/(N*m), 6 Hz): 1 deg would need up to 87 N*m at low frequency;
    # max_amplitude_nm=30 caps the moment there, the lines near the resonance are sized down
    # to the target, no roll passes (1 - margin) of the limit, and every line reaches the
    # SNR it was sized for (within 3 dB).
    p = params(**{'excitation': 'stepped', 'count': 12, 'f_min_hz': 1.0,
                  'ranging.enabled': True, 'ranging.max_amplitude_nm': 30.0})
    session = FviSession(p)
    samples: list[RigOutputs] = []
    run_on_rig(session, RigSimulator(SimRigParams(), plant('high_6hz')),
               observer=samples.append)
    assert session.state == 'done'
    moment = np.abs([s.disturbance_nm for s in samples])
    assert np.max(moment) <= 30.0 + 1e-9
    assert np.max(np.abs(np.degrees([s.roll_rad for s in samples]))) < 3.0
    sweep = fit_candidates(session.points)
    # (A held moment's line is its amplitude times sinc(pi f / 200 Hz): 0.4 % less at 10 Hz.)
    capped = [pt for pt in sweep if pt.input_amplitude > 0.99 * 30.0]
    free = [pt for pt in sweep if pt.input_amplitude < 0.99 * 30.0]
    assert len(capped) >= 8 and len(free) >= 2
    assert all(pt.snr_db > p.ranging.min_snr_db - 3.0 for pt in sweep)
    for pt in free:                                       # the target set these
        assert math.degrees(pt.output_amplitude) == pytest.approx(1.0, rel=0.1)
        assert 5.0 < pt.f_hz < 7.0


def test_a_probe_too_weak_runs_again_larger_then_gives_up() -> None:
    # A rig that barely answers (1e-7 rad/(N*m)): the probe sees noise; it is run again at
    # 10 times the moment, then at max_amplitude_nm, then the sweep aborts saying why. The
    # moment never passes max_amplitude_nm.
    p = params(**{'excitation': 'multisine', 'count': 8, 'f_min_hz': 1.0,
                  'settle_min_s': 2.0, 'ranging.enabled': True,
                  'ranging.max_amplitude_nm': 30.0})
    tiny = TransferFunction.from_coefficients([1e-7 * 400.0], [1.0, 10.0, 400.0])
    session = FviSession(p)
    samples: list[RigOutputs] = []
    run_on_rig(session, RigSimulator(SimRigParams(), tiny), observer=samples.append)
    assert session.state == 'aborted' and 'the probe sizes nothing' in session.reason
    assert 'round 3 of ranging.probe_rounds=3' in session.reason
    peaks = [seg.peak_nm() for seg in session.plan.segments]
    assert [seg.kind for seg in session.plan.segments] == [PROBE] * 3
    assert peaks == pytest.approx([1.0, 10.0, 30.0], rel=1e-3)
    assert max(seg.peak_bound_nm() for seg in session.plan.segments) <= 30.0 + 1e-9
    assert np.max(np.abs([s.disturbance_nm for s in samples])) <= 30.0 + 1e-9
    warnings = [e.message for e in session.drain_events() if e.kind == 'probe']
    assert len(warnings) == 2 and 'probing again at 10 N*m' in warnings[0]


@pytest.fixture(scope='module')
def staged() -> FviSession:
    """T0, multisine with ranging and a refinement that cannot reach its tolerance (2 passes)."""
    p = params(**{'excitation': 'multisine', 'ranging.enabled': True, 'refine.enabled': True,
                  'refine.wn_tolerance_pct': 1e-4, 'refine.max_passes': 2,
                  'refine.lines_per_pass': 3})
    session = FviSession(p)
    plans = []

    def observe(_: RigOutputs) -> None:
        if not plans or plans[-1] is not session.plan:
            plans.append(session.plan)

    run_on_rig(session, RigSimulator(SimRigParams(), t0()), observer=observe)
    assert session.state == 'done', session.reason
    session.plans = plans  # type: ignore[attr-defined]
    return session


def test_the_plan_holds_every_segment_that_ran(staged: FviSession) -> None:
    plan = staged.plan
    kinds = [seg.kind for seg in plan.segments]
    probes = kinds.count(PROBE)                           # a round, or two if unsettled
    assert probes in (1, 2) and staged.planner.probe_round == probes
    assert kinds == [PROBE] * probes + ['multisine'] + [REFINE] * 6
    assert [seg.index for seg in plan.segments] == list(range(len(kinds)))
    for a, b in zip(plan.segments, plan.segments[1:]):
        assert b.start_ns >= a.end_ns                     # one time line, no overlap
    assert plan_from_json(plan_to_json(plan)) == plan
    # Each plan the session held was a new object (so the node encodes it again) and the
    # beginning of the next: a segment, once planned, never changes.
    plans = staged.plans  # type: ignore[attr-defined]
    assert len(plans) == probes + 3                        # probe(s), sweep, 2 passes
    for a, b in zip(plans, plans[1:]):
        assert b.segments[:len(a.segments)] == a.segments
    assert plans[-1] is plan


def test_an_offline_analysis_gets_the_same_points_from_the_plan(staged: FviSession) -> None:
    # What a recording's analysis does: estimate_segment for each segment of the last plan,
    # from the same start, on the recorded moment and roll; fit what fitted() says.
    plan, start = staged.plan, staged.plan_start_ns
    assert start is not None
    again = [pt for seg in plan.segments
             for pt in estimate_segment(seg, start, staged.moment, staged.roll)]
    assert again == staged.points
    chosen = [pt for pt in again if fitted(plan.segments[pt.segment])]
    assert chosen == fit_candidates(staged.points)
    assert all(pt.kind == plan.segments[pt.segment].kind for pt in again)
    assert {pt.kind for pt in again if pt not in chosen} == {PROBE}


def test_refinement_that_cannot_reach_its_tolerance_says_so(staged: FviSession) -> None:
    planner = staged.planner
    assert planner.converged is False and planner.passes == 2 and planner.finished
    notes = [e for e in staged.drain_events() if e.kind in ('refine', 'refined')]
    assert [e.kind for e in notes] == ['refine', 'refine', 'refined']
    assert notes[-1].level == 'warn' and 'NOT known within' in notes[-1].message
    assert 'refine.max_passes=2' in notes[-1].message
    # The refinement lines sit at the resonance (2.116 Hz, half-bandwidth 0.12 Hz).
    for seg in staged.plan.segments:
        if seg.kind == REFINE:
            assert abs(seg.lines_hz[0] - 2.1156) < 3 * 0.0582 * 2.1156 + 0.01


def test_refinement_converges_after_a_coarse_first_pass() -> None:
    # Four stepped lines (0.1, 0.46, 2.16, 10 Hz) miss the 1 Hz resonance (damping 0.1);
    # without ranging the refinement adds lines at amplitude_nm around it until f_n and
    # zeta are known within 0.1 % and 2 % (2 u).
    p = params(**{'count': 4, 'refine.enabled': True, 'refine.max_passes': 4})
    true = plant('no_zero')
    session = FviSession(p)
    run_on_rig(session, RigSimulator(SimRigParams(), true), observer=None)
    assert session.state == 'done'
    planner = session.planner
    assert planner.converged is True and 1 <= planner.passes <= 4
    refine = [seg for seg in session.plan.segments if seg.kind == REFINE]
    assert len(refine) == 4 * planner.passes
    assert all(seg.amplitudes_nm[0] <= p.amplitude_nm for seg in refine)
    assert all(0.7 < seg.lines_hz[0] < 1.3 for seg in refine)
    fit = fit_frf(fit_candidates(session.points), p.fit)
    res = resonance(fit)
    assert res is not None
    assert res.wn_rad_s == pytest.approx(2 * math.pi * 1.0, rel=0.002)
    assert 2 * res.wn_rel <= 0.001 and 2 * res.zeta_rel <= 0.02


def test_segment_kinds_are_checked_in_json() -> None:
    seg = Segment(0, 'chirp', (1.0,), (5.0,), (0.0,), 1.0, 4, 800, 0, 10, 20, 30, 40)
    text = plan_to_json(type(stepped_plan(FviParams()))('stepped', (seg,), 200.0))
    with pytest.raises(ConfigError, match="kind 'chirp' is none of"):
        plan_from_json(text)


def test_an_unsettled_probe_runs_again_settled_as_its_fit_asks() -> None:
    # A lightly damped rig (1.5 Hz, zeta 0.01: a time constant of 10.6 s): the first probe
    # settles settle_min_s (8 s), its fit asks far more; the next round settles that, and the
    # sweep settles at least 6 of the rig's true time constants.
    from his_control.sim.fvi_unknown import identify
    out = identify(plant('light'), {'excitation': 'multisine', 'ranging.enabled': True})
    segs = out.session.plan.segments
    settle = [(s.window_start_ns - s.start_ns - s.ramp_ns) / NS for s in segs]
    probes = [i for i, s in enumerate(segs) if s.kind == PROBE]
    assert len(probes) >= 2 and settle[probes[0]] == pytest.approx(8.0)
    assert settle[probes[1]] > 3 * 8.0
    (sweep,) = [i for i, s in enumerate(segs) if s.kind == 'multisine']
    assert settle[sweep] >= 6 / (0.01 * 2 * math.pi * 1.5)
    notes = [e.message for e in out.session.drain_events() if e.kind == 'probe']
    assert notes and 'the probe settled 8.0 s' in notes[0] and 'probing again' in notes[0]
    assert out.frf_error < 0.02
