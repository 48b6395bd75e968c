"""FRF estimation at exact lines, excitation design and the sweep state machine (no ROS)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from his_control.core.units import NS
from his_control.core.errors import ConfigError, SampleError
from his_control.core.fvi import (FviParams, FviSession, Segment, Signal, build_plan,
                                  estimate_segment, held_phasors, log_harmonics,
                                  multisine_phases, sampled_phasors, stepped_plan)
from his_control.core.lti import StateSpace, TransferFunction, observability_form, simulate
from his_control.core.model_io import load_model
from his_control.core.params import from_flat, load_node_yaml, to_flat
from his_control.resources import config_path

CONFIG = Path(__file__).resolve().parents[2] / 'config'
FS = 200.0
DT_NS = int(NS / FS)


@pytest.fixture(scope='module')
def t0_si() -> TransferFunction:
    return load_model(config_path('models/paper_t0.yaml')).si()


def sine_response(tf: TransferFunction, seg: Segment,
                  t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact samples of the input sum_k a_k sin(w_k tau + phi_k) and the plant's response.

    The sines come from oscillator states (c, s)' = w (-s, c) appended to the plant's
    observability form: the augmented system is autonomous, so lti.simulate (an exact matrix
    exponential) gives the continuous-time response at the samples, from rest at t_ns[0].
    """
    p = observability_form(tf)
    n, k = p.n_states, len(seg.lines_hz)
    A = np.zeros((n + 2 * k, n + 2 * k))
    A[:n, :n] = p.A
    c_out = np.zeros(n + 2 * k)
    c_out[:n] = p.C[0]
    x0 = np.zeros(n + 2 * k)
    tau0 = (t_ns[0] - seg.window_start_ns) / NS
    for i, (f, a, ph) in enumerate(zip(seg.lines_hz, seg.amplitudes_nm, seg.phases_rad)):
        w = 2 * np.pi * f
        ci, si = n + 2 * i, n + 2 * i + 1
        A[ci, si], A[si, ci] = -w, w
        A[:n, si] = a * p.B[:, 0]            # the plant is driven by u = sum a_k s_k
        c_out[si] = a * p.D[0, 0]
        x0[ci], x0[si] = math.cos(w * tau0 + ph), math.sin(w * tau0 + ph)
    ss = StateSpace(A, np.zeros((n + 2 * k, 1)), c_out[None, :], np.zeros((1, 1)))
    y, x = simulate(ss, np.zeros(t_ns.size), (t_ns[1] - t_ns[0]) / NS, x0)
    amps = np.asarray(seg.amplitudes_nm)
    u = x[:, n + 1::2] @ amps
    return u, y[:, 0]


def run_segment(tf: TransferFunction, seg: Segment) -> list:
    t = np.arange(seg.start_ns, seg.window_end_ns + DT_NS, DT_NS, dtype=np.int64)
    u, y = sine_response(tf, seg, t)
    return estimate_segment(seg, 0, Signal('sampled', list(t), list(u)),
                            Signal('sampled', list(t), list(y)))


def test_stepped_sines_recover_t0_exactly(t0_si: TransferFunction) -> None:
    # Noiseless, settled (30 s: T0's transient e^{-0.77 t} is 1e-10 by then): the estimate is
    # T0's frequency response to 1e-6 at every quantised frequency.
    params = FviParams(count=5, f_min_hz=0.2, f_max_hz=9.0, settle_min_s=30.0, ramp_periods=0.0)
    plan = stepped_plan(params)
    assert len(plan.segments) == 5
    for seg in plan.segments:
        (point,) = run_segment(t0_si, seg)
        exact = t0_si.freqresp(np.array([2 * np.pi * point.f_hz]))[0]
        assert abs(point.g / exact - 1) < 1e-6, (point.f_hz, point.g, exact)
        assert point.coherence > 1 - 1e-9
        assert point.std < 1e-6 * abs(point.g)
        assert point.samples == seg.samples


def test_multisine_recovers_t0_exactly(t0_si: TransferFunction) -> None:
    params = FviParams(excitation='multisine', count=12, f_min_hz=0.2, f_max_hz=9.0,
                       settle_min_s=30.0, measure_periods=2, measure_min_s=0.0)
    (seg,) = build_plan(params).segments
    points = run_segment(t0_si, seg)
    assert len(points) == 12
    w = 2 * np.pi * np.array([p.f_hz for p in points])
    g = np.array([p.g for p in points])
    assert np.max(np.abs(g / t0_si.freqresp(w) - 1)) < 1e-6
    assert min(p.coherence for p in points) > 1 - 1e-9


def test_sampled_phasors_are_the_dft_bin() -> None:
    # Uniform samples over M whole periods: least squares on cos/sin/1 is 2 F[M] / N exactly.
    rng = np.random.default_rng(3)
    n, periods = 400, 7
    t = np.arange(n, dtype=np.int64) * DT_NS
    x = rng.standard_normal(n)
    f = periods * FS / n
    est = sampled_phasors(t, x, np.array([f]), 0, 0, n * DT_NS).values[0]
    assert est == pytest.approx(2 * np.fft.fft(x)[periods] / n, abs=1e-12)
    # A multisine line h over M periods is bin M h.
    lines = np.array([1, 3, 10]) * f                        # base: one period = n / 7
    est = sampled_phasors(t, x, lines, 0, 0, n * DT_NS).values
    np.testing.assert_allclose(est, 2 * np.fft.fft(x)[[7, 21, 70]] / n, atol=1e-12)


def test_whole_periods_are_leakage_free() -> None:
    # A line among a large offset, a harmonic and a neighbouring bin's sine: over whole periods
    # the line comes out exact; the same DFT over a window that is not whole periods leaks.
    n, periods = 600, 6
    f = periods * FS / n                                    # 2 Hz
    t = np.arange(2 * n, dtype=np.int64) * DT_NS
    tau = t / NS
    line = 0.3 * np.cos(2 * np.pi * f * tau + 0.4)
    other = 5.0 + 2.0 * np.sin(2 * np.pi * 3 * f * tau) + \
        1.5 * np.cos(2 * np.pi * (periods + 1) / periods * f * tau)
    exact = 0.3 * np.exp(0.4j)
    est = sampled_phasors(t, line + other, np.array([f]), 0, 0, n * DT_NS).values[0]
    assert abs(est - exact) < 1e-12
    n_bad = n + n // (2 * periods)                          # six and a half periods
    x = (line + other)[:n_bad]
    k = np.exp(-2j * np.pi * f * tau[:n_bad])
    leaky = 2 * np.sum(x * k) / n_bad
    assert abs(leaky - exact) > 0.05


def test_frequencies_hold_whole_samples_in_whole_periods() -> None:
    params = FviParams()
    wanted = np.geomspace(params.f_min_hz, params.f_max_hz, params.count)
    plan = stepped_plan(params)
    assert len(plan.segments) == params.count
    for seg, f_req in zip(plan.segments, wanted):
        (f,) = seg.lines_hz
        assert seg.samples * f / FS == pytest.approx(seg.periods, abs=1e-9)
        assert abs(f / f_req - 1) <= 1 / (2 * seg.samples) + 1e-12
        assert seg.window_end_ns - seg.window_start_ns == seg.samples * DT_NS
        assert seg.periods >= params.measure_periods
        assert seg.periods / f >= params.measure_min_s - 1e-9
        assert seg.window_start_ns - seg.start_ns >= params.settle_min_s * NS
    starts = [s.start_ns for s in plan.segments]
    ends = [s.end_ns for s in plan.segments]
    assert starts[1:] == ends[:-1]                          # back to back


def test_held_phasors_are_exact_for_a_staircase() -> None:
    # A staircase held T: X = (2/N) sum u_k e^{-j w k T} (1 - e^{-j w T}) / (j w T), closed
    # form; the hold's half-sample delay is the factor's phase, -w T / 2.
    rng = np.random.default_rng(5)
    n, periods = 250, 5
    f = periods * FS / n
    u = rng.standard_normal(n)
    t = np.arange(n, dtype=np.int64) * DT_NS
    est = held_phasors(t, u, np.array([f]), 0, 0, n * DT_NS).values[0]
    w, T = 2 * np.pi * f, 1 / FS
    closed = 2 / n * np.sum(u * np.exp(-1j * w * np.arange(n) * T)) * \
        (1 - np.exp(-1j * w * T)) / (1j * w * T)
    assert est == pytest.approx(closed, abs=1e-12)


def test_held_input_accounts_for_the_zero_order_hold(t0_si: TransferFunction) -> None:
    # The plant driven by a 1 kHz staircase (lti.simulate: exact ZOH), roll sampled at 1 kHz.
    # With the input read as held, G is T0's response up to the aliased images
    # (|G(j w)| at 1 kHz - f is tiny): 2e-4 here. Read as point samples, the estimate is
    # off by the hold's half-sample delay: a phase lag of w T / 2.
    fs = 1000.0
    dt_ns = int(NS / fs)
    ss = observability_form(t0_si)
    for f_req in (0.5, 2.0, 8.0):
        periods = 8
        n = int(round(periods * fs / f_req))
        f = periods * fs / n
        steps = n + int(30 * fs)
        t = np.arange(steps, dtype=np.int64) * dt_ns
        u = np.sin(2 * np.pi * f * t / NS)
        y, _ = simulate(ss, u, 1 / fs)
        w0, w1 = int(30 * fs) * dt_ns, steps * dt_ns
        seg = Segment(0, 'sine', (f,), (1.0,), (0.0,), f, periods, n, 0, 0, w0, w1, w1)
        out = Signal('sampled', list(t), list(y[:, 0]))
        exact = t0_si.freqresp(np.array([2 * np.pi * f]))[0]
        (held,) = estimate_segment(seg, 0, Signal('held', list(t), list(u)), out)
        (point,) = estimate_segment(seg, 0, Signal('sampled', list(t), list(u)), out)
        assert abs(held.g / exact - 1) < 2e-4
        half_sample = 2 * np.pi * f / fs / 2
        assert np.angle(point.g / exact) == pytest.approx(-half_sample, rel=0.01)


def test_hold_before_reads_a_moment_reported_at_the_end_of_its_hold(
        t0_si: TransferFunction) -> None:
    # A moment constant over each 5 ms block, reported at the block's end (sim_rig's truth),
    # drives the plant: read as hold_before it is the applied staircase exactly; read as
    # point samples it looks half a block (2.5 ms) late.
    ss = observability_form(t0_si)
    rng = np.random.default_rng(11)
    f, periods, n = 2.0, 4, 400
    settle = 6000
    steps = settle + n
    t = np.arange(steps + 1, dtype=np.int64) * DT_NS
    # A jittery command path: each block applies the sine's value from 0-2 blocks earlier.
    lag = rng.integers(0, 3, steps)
    k = np.maximum(np.arange(steps) - lag, 0)
    u = np.sin(2 * np.pi * f * k * DT_NS / NS)
    y, _ = simulate(ss, u, 1 / FS)
    w0, w1 = settle * DT_NS, steps * DT_NS
    seg = Segment(0, 'sine', (f,), (1.0,), (0.0,), f, periods, n, 0, 0, w0, w1, w1)
    out = Signal('sampled', list(t[:-1]), list(y[:, 0]))
    # Block j (from t_j to t_j+1) is reported at t_j+1.
    held = Signal('held', list(t[:-1]), list(u))
    before = Signal('hold_before', list(t[1:]), list(u))
    point = Signal('sampled', list(t[1:]), list(u))
    (g_held,) = estimate_segment(seg, 0, held, out)
    (g_before,) = estimate_segment(seg, 0, before, out)
    (g_point,) = estimate_segment(seg, 0, point, out)
    assert g_before.g == pytest.approx(g_held.g, rel=1e-12)
    # Lost samples break the hold: a window with gaps over more than 5 % of it is refused.
    keep = np.ones(steps, dtype=bool)
    keep[settle + 100:settle + 130] = False                  # 30 of 400 samples: 7.5 %
    gappy = Signal('hold_before', list(t[1:][keep]), list(u[keep]))
    with pytest.raises(SampleError, match='moment samples missing over 8 %'):
        estimate_segment(seg, 0, gappy, out)
    exact = t0_si.freqresp(np.array([2 * np.pi * f]))[0]
    # Left: the jittered staircase's images above 100 Hz, aliased by the 200 Hz roll samples.
    assert abs(g_before.g / exact - 1) < 1e-2
    assert np.angle(g_point.g / exact) == pytest.approx(2 * np.pi * f * 0.0025, rel=0.1)


def test_noise_shows_in_coherence_and_uncertainty(t0_si: TransferFunction) -> None:
    # White noise sigma on the output: the reported standard uncertainty matches the actual
    # scatter of G over 200 seeds (within 15 %) and 2 sigma / sqrt(N) / |U| in theory; the
    # coherence drops below 1, the more the noisier.
    params = FviParams(count=1, f_min_hz=2.0, f_max_hz=2.0, settle_min_s=30.0,
                       ramp_periods=0.0, measure_periods=4)
    (seg,) = stepped_plan(params).segments
    t = np.arange(seg.start_ns, seg.window_end_ns + DT_NS, DT_NS, dtype=np.int64)
    u, y = sine_response(t0_si, seg, t)
    exact = t0_si.freqresp(np.array([2 * np.pi * seg.lines_hz[0]]))[0]
    inp = Signal('sampled', list(t), list(u))
    summary = {}
    for sigma in (1e-4, 1e-3):
        errors, stds, coh = [], [], []
        for seed in range(200):
            rng = np.random.default_rng(seed)
            noisy = y + sigma * rng.standard_normal(y.size)
            (p,) = estimate_segment(seg, 0, inp, Signal('sampled', list(t), list(noisy)))
            errors.append(abs(p.g - exact))
            stds.append(p.std)
            coh.append(p.coherence)
        actual = math.sqrt(np.mean(np.square(errors)))
        reported = float(np.mean(stds))
        theory = 2 * sigma / math.sqrt(seg.samples) / 5.0      # |U| = amplitude 5 N*m
        assert reported == pytest.approx(actual, rel=0.15)
        assert reported == pytest.approx(theory, rel=0.05)
        summary[sigma] = (reported, 1 - float(np.mean(coh)))
    assert summary[1e-3][0] == pytest.approx(10 * summary[1e-4][0], rel=0.05)
    # 1 - coherence grows with the noise power: 100 times for 10 times the noise.
    assert summary[1e-4][1] > 1e-8
    assert summary[1e-3][1] == pytest.approx(100 * summary[1e-4][1], rel=0.2)


def test_multisine_design() -> None:
    params = FviParams(excitation='multisine')
    (seg,) = build_plan(params).segments
    h = np.round(np.asarray(seg.lines_hz) / seg.base_hz).astype(int)
    np.testing.assert_allclose(np.asarray(seg.lines_hz), h * seg.base_hz, rtol=1e-12)
    assert len(set(h)) == params.count == h.size and np.all(np.diff(h) > 0)
    assert seg.lines_hz[0] == pytest.approx(params.f_min_hz)
    assert seg.lines_hz[-1] <= params.f_max_hz + 1e-9
    assert seg.samples == seg.periods * int(round(FS / seg.base_hz))
    assert build_plan(params).peak_moment_nm() == pytest.approx(params.amplitude_nm, rel=1e-3)
    # Crest factor: below Schroeder's starting phases and random ones (a single sine: 1.41).
    _, cf = multisine_phases(list(h), 2000)
    n = np.arange(2000) / 2000
    theta = 2 * np.pi * np.outer(n, h)
    k = np.arange(1, h.size + 1)

    def crest(p: np.ndarray) -> float:
        x = np.sin(theta + p).sum(axis=1)
        return float(np.max(np.abs(x)) / np.sqrt(np.mean(x ** 2)))

    assert cf < 1.9
    assert cf < crest(-np.pi * k * (k - 1) / h.size)
    assert cf < crest(np.random.default_rng(0).uniform(0, 2 * np.pi, h.size))
    assert log_harmonics(100, 5) == [1, 3, 10, 32, 100]
    with pytest.raises(ConfigError, match='lines do not fit'):
        log_harmonics(10, 11)


@pytest.mark.parametrize('values,match', [
    ({'f_min_hz': 5.0, 'f_max_hz': 1.0}, 'below f_min_hz'),
    ({'f_max_hz': 60.0}, 'sample_rate_hz above'),
    ({'f_max_hz': 10.0, 'publish_rate_hz': 30.0}, 'publish_rate_hz above'),
    ({'measure_periods': 1}, 'at least 2'),
    ({'roll_limit_deg': 0.0}, 'greater than 0'),
    ({'count': 3, 'f_min_hz': 1.0, 'f_max_hz': 1.0}, 'f_max_hz > f_min_hz'),
    ({'excitation': 'chirp'}, 'one of'),
    ({'roll_type': 'float'}, 'one of'),
])
def test_bad_parameters_are_refused(values: dict[str, object], match: str) -> None:
    from his_control.ros.fvi_sweep import FviSweepParams
    with pytest.raises(ConfigError, match=match):
        from_flat(FviSweepParams, values)


def test_too_many_multisine_lines_are_refused() -> None:
    with pytest.raises(ConfigError, match='lines do not fit'):
        build_plan(FviParams(excitation='multisine', count=20, f_min_hz=1.0, f_max_hz=10.0))


def test_config_file_holds_the_defaults() -> None:
    from his_control.ros.fvi_sweep import FviSweepParams
    values = load_node_yaml(CONFIG / 'fvi_sweep.yaml', 'fvi_sweep')
    assert to_flat(from_flat(FviSweepParams, values)) == to_flat(FviSweepParams())
    assert set(values) == set(to_flat(FviSweepParams()))


# --- the state machine -----------------------------------------------------------------------

def quick_params(**kw: object) -> FviParams:
    base = dict(count=2, f_min_hz=1.0, f_max_hz=2.0, settle_min_s=0.5, settle_periods=0.0,
                measure_periods=2, measure_min_s=0.0, ramp_max_s=0.2, abort_ramp_s=0.5)
    base.update(kw)
    return from_flat(FviParams, base)


def drive(session: FviSession, roll: object, t_end_s: float, t0_ns: int = NS,
          measured: bool = False, subscribers: object = lambda t: 1) -> list[float]:
    """Call command() every 5 ms and feed roll(t_s, u) as the measurement; the commands.

    ``measured``: also report each command as a measured moment at the next tick (the value
    in force over the interval before that stamp, like sim_rig). ``subscribers(t_s)``: the
    moment's matched subscriber count before each tick (one: the rig).
    """
    session.start(t0_ns)
    out = []
    t = t0_ns
    u = 0.0
    while t < t0_ns + t_end_s * NS and not session.finished:
        session.set_subscribers(subscribers((t - t0_ns) / NS))  # type: ignore[operator]
        if measured and out:
            session.on_input(t, out[-1])
        u = session.command(t)
        out.append(u)
        value = roll((t - t0_ns) / NS, u)  # type: ignore[operator]
        if value is not None:
            session.on_roll(t, value)
        t += DT_NS
    return out


def test_session_runs_every_step_to_done() -> None:
    s = FviSession(quick_params())
    commands = drive(s, lambda t, u: 1e-3 * u, 60.0)
    kinds = [e.kind for e in s.drain_events()]
    assert kinds[:3] == ['waiting', 'started', 'segment']
    assert kinds.count('segment') == 2 and kinds.count('point') == 2 and kinds[-1] == 'done'
    assert s.state == 'done' and len(s.points) == 2
    for p in s.points:
        # A static gain through a held command sampled at the command rate: 1e-3 up to the
        # half-sample hold (its phase w T / 2) and sinc amplitude.
        assert abs(p.g) == pytest.approx(1e-3, rel=1e-3)
        assert abs(np.angle(p.g)) < 2 * np.pi * p.f_hz / FS
    assert commands[-1] == 0.0
    assert max(abs(c) for c in commands) <= s.params.amplitude_nm + 1e-12
    assert s.progress().time_left_s == 0.0 and s.progress().points == 2


def test_roll_beyond_the_limit_aborts_and_ramps_to_zero() -> None:
    s = FviSession(quick_params(roll_limit_deg=2.0, abort_ramp_s=0.5))
    trip_s = 1.0
    commands = drive(s, lambda t, u: math.radians(3.0) if t >= trip_s else 0.0, 10.0)
    events = s.drain_events()
    abort = [e for e in events if e.kind == 'abort']
    assert len(abort) == 1 and abort[0].level == 'error'
    assert 'beyond the limit 2 deg' in abort[0].message and s.reason.startswith('roll 3.00')
    assert s.state == 'aborted' and events[-1].kind == 'stopped'
    k = int(round(trip_s * FS))                             # the tick the abort came in
    u_abort = commands[k]
    assert abs(u_abort) > 0.1                               # it was exciting
    ramp = np.array(commands[k + 1:])
    expected = u_abort * (1 - np.arange(1, ramp.size + 1) * DT_NS / (0.5 * NS))
    np.testing.assert_allclose(ramp[:-1], expected[:-1], atol=1e-12)   # linear to zero
    assert ramp[-1] == 0.0 and ramp.size == int(0.5 * FS)
    assert s.command(s._now + NS) == 0.0                    # and stays at zero
    assert s.progress().state == 'aborted' and 'limit' in s.progress().reason


def test_lost_roll_measurement_aborts() -> None:
    s = FviSession(quick_params(roll_timeout_s=0.2))
    drive(s, lambda t, u: 0.0 if t < 1.0 else None, 5.0)
    assert s.state == 'aborted' and 'roll measurement lost' in s.reason
    # The abort came 0.2 s after the last sample, give or take one 5 ms tick.
    abort = next(e for e in s.drain_events() if e.kind == 'abort')
    assert (abort.t_ns - NS) / NS == pytest.approx(1.0 + 0.2, abs=0.011)


def test_measured_moment_gives_the_points_of_the_command() -> None:
    # The same run read from a measured moment (hold_before) and from the commands held.
    def roll(t: float, u: float) -> float:
        return 1e-3 * u

    commanded = FviSession(quick_params())
    drive(commanded, roll, 60.0)
    measured = FviSession(quick_params(input_source='joint_state'))
    drive(measured, roll, 60.0, measured=True)
    assert measured.state == commanded.state == 'done'
    assert measured.moment.kind == 'hold_before'
    for a, b in zip(measured.points, commanded.points, strict=True):
        assert a.g == pytest.approx(b.g, rel=1e-12)


def test_lost_roll_samples_are_tolerated_and_said() -> None:
    # A fifth of the roll samples lost at random: every point is still estimated (within 1 %
    # of the full record's: the held command's images fall differently on the samples left),
    # and a warning says how many samples the window had.
    rng = np.random.default_rng(2)
    full = FviSession(quick_params())
    drive(full, lambda t, u: 1e-3 * u, 60.0)
    s = FviSession(quick_params())
    drive(s, lambda t, u: 1e-3 * u if rng.random() > 0.2 else None, 60.0)
    assert s.state == 'done' and len(s.points) == 2
    warnings = [e.message for e in s.drain_events() if e.kind == 'warning']
    assert len(warnings) == 2 and 'roll samples' in warnings[0]
    for a, b in zip(s.points, full.points, strict=True):
        assert a.samples < 0.9 * b.samples
        assert abs(a.g / b.g - 1) < 0.01


def test_lost_moment_measurement_aborts() -> None:
    s = FviSession(quick_params(input_source='joint_state', roll_timeout_s=0.2))
    drive(s, lambda t, u: 0.0, 5.0)               # the roll comes, the moment never does
    assert s.state == 'aborted' and 'moment measurement lost' in s.reason


def test_no_roll_measurement_never_moves_the_rig() -> None:
    s = FviSession(quick_params(start_timeout_s=1.0))
    commands = drive(s, lambda t, u: None, 5.0)
    assert s.state == 'aborted' and 'no roll measurement' in s.reason
    assert all(c == 0.0 for c in commands)
    assert (len(commands) - 1) * DT_NS / NS == pytest.approx(1.0, abs=0.011)


def test_no_subscriber_never_moves_the_rig() -> None:
    # The roll comes, nobody listens to the moment: the sweep never excites and gives up
    # after start_timeout_s, saying why.
    s = FviSession(quick_params(start_timeout_s=1.0))
    commands = drive(s, lambda t, u: 0.0, 5.0, subscribers=lambda t: 0)
    assert s.state == 'aborted' and all(c == 0.0 for c in commands)
    assert s.reason == '0 of min_subscribers=1 subscriber(s) of the moment within 1 s'
    assert (len(commands) - 1) * DT_NS / NS == pytest.approx(1.0, abs=0.011)


def test_excitation_waits_for_the_subscribers() -> None:
    # Two listeners wanted (a rig and a recorder, say); the second comes at 0.5 s: the
    # excitation starts at that tick, from zero (the ramp in), and the sweep runs to the end.
    s = FviSession(quick_params(min_subscribers=2))
    commands = drive(s, lambda t, u: 1e-3 * u, 60.0, subscribers=lambda t: 1 if t < 0.5 else 2)
    assert s.state == 'done' and len(s.points) == 2
    first = next(i for i, c in enumerate(commands) if c != 0.0)
    assert first == int(round(0.5 * FS)) + 1      # the tick after the plan's zero start
    assert abs(commands[first]) < 0.01 * s.params.amplitude_nm       # ramped in
    assert s.plan_start_ns == NS + int(round(0.5 * FS)) * DT_NS


def test_subscriber_lost_mid_sweep_aborts_with_the_ramp() -> None:
    s = FviSession(quick_params(abort_ramp_s=0.5))
    lost_s = 1.0
    commands = drive(s, lambda t, u: 1e-3 * u, 10.0,
                     subscribers=lambda t: 1 if t < lost_s else 0)
    assert s.state == 'aborted' and 'the rig stopped listening' in s.reason
    assert s.reason.startswith('the moment has 0 subscriber(s)')
    k = int(round(lost_s * FS))
    u_abort = commands[k - 1]
    assert abs(u_abort) > 0.1
    ramp = np.array(commands[k:])
    expected = u_abort * (1 - np.arange(1, ramp.size + 1) * DT_NS / (0.5 * NS))
    np.testing.assert_allclose(ramp[:-1], expected[:-1], atol=1e-12)
    assert ramp[-1] == 0.0


def test_min_subscribers_zero_does_not_wait() -> None:
    s = FviSession(quick_params(min_subscribers=0))
    drive(s, lambda t, u: 1e-3 * u, 60.0, subscribers=lambda t: 0)
    assert s.state == 'done' and len(s.points) == 2


def test_non_finite_roll_is_ignored_and_said() -> None:
    s = FviSession(quick_params())
    s.start(NS)
    s.on_roll(NS, float('nan'))
    assert s.command(NS) == 0.0 and s.state == 'waiting'
    assert any(e.kind == 'warning' and 'non-finite' in e.message for e in s.drain_events())


def test_immediate_stop_without_ramp() -> None:
    s = FviSession(quick_params())
    drive(s, lambda t, u: 0.0, 1.0)
    assert s.state == 'running'
    s.abort(s._now, 'deactivated', ramp=False)
    assert s.state == 'aborted' and s.command(s._now + DT_NS) == 0.0


def test_session_refuses_a_second_start() -> None:
    s = FviSession(quick_params())
    s.start(NS)
    with pytest.raises(ConfigError, match='cannot start'):
        s.start(2 * NS)


@pytest.mark.parametrize('excitation', ['stepped', 'multisine'])
def test_a_plan_goes_through_json_unchanged(excitation: str) -> None:
    from his_control.core.fvi import plan_from_json, plan_to_json
    plan = build_plan(FviParams(excitation=excitation, count=12))
    assert plan_from_json(plan_to_json(plan)) == plan


@pytest.mark.parametrize('excitation', ['stepped', 'multisine'])
def test_a_staged_plan_goes_through_json_unchanged(excitation: str) -> None:
    # A plan as ranging and refinement grow it: the probe (kind probe), the sweep after it,
    # a refinement line; every kind and time comes back exactly.
    from his_control.core.fvi import PROBE, REFINE, plan_from_json, plan_to_json, probe_plan
    from his_control.core.fvi.excitation import extended, shifted, sine_segment
    p = from_flat(FviParams, {'excitation': excitation, 'count': 12, 'ranging.enabled': True})
    plan = probe_plan(p)
    sweep = build_plan(p).segments
    at = plan.duration_ns + 12_345
    plan = extended(plan, tuple(shifted(seg, len(plan.segments) + i, at)
                                for i, seg in enumerate(sweep)))
    plan = extended(plan, (sine_segment(p, len(plan.segments), REFINE, 2.1 + 1e-13, 9, 857,
                                        17.25, plan.duration_ns, 11.5),))
    kinds = {seg.kind for seg in plan.segments}
    assert kinds == {PROBE, REFINE, 'sine' if excitation == 'stepped' else 'multisine'}
    back = plan_from_json(plan_to_json(plan))
    assert back == plan
    assert [seg.kind for seg in back.segments] == [seg.kind for seg in plan.segments]


@pytest.mark.parametrize('text, why', [
    ('', 'not an excitation plan'),
    ('{"kind": "stepped", "sample_rate_hz": 200, "segments": []}', 'no segments'),
    ('{"kind": "stepped", "sample_rate_hz": 200, "segments": [[0, "sine"]]}', '2 fields'),
    ('{"kind": "stepped", "sample_rate_hz": 200, "segments": '
     '[[0, "sine", [1.0], [5.0], [0.0], 1.0, 4, 800, 0, 10, 5, 3, 20]]}', 'out of order'),
    ('{"kind": "stepped", "sample_rate_hz": 200, "segments": '
     '[[0, "sine", [1.0, 2.0], [5.0], [0.0], 1.0, 4, 800, 0, 10, 5, 30, 40]]}', 'do not match'),
    ('{"kind": "stepped", "sample_rate_hz": -1, "segments": '
     '[[0, "sine", [1.0], [5.0], [0.0], 1.0, 4, 800, 0, 10, 5, 30, 40]]}', 'no sample rate'),
])
def test_a_damaged_plan_is_refused_with_the_reason(text: str, why: str) -> None:
    from his_control.core.fvi import plan_from_json
    with pytest.raises(ConfigError, match=why):
        plan_from_json(text)
