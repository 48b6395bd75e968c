"""FVI end to end on the simulated rig, no ROS: LVDT noise, fit, safety abort."""
from __future__ import annotations

import math

import numpy as np
import pytest

from his_control.analysis.fvi_report import fit_points
from his_control.core.fvi import FviParams, FviSession
from his_control.core.lti import TransferFunction
from his_control.core.model_io import load_model
from his_control.core.params import from_flat
from his_control.resources import config_path
from his_control.sim.fvi_harness import run_on_rig
from his_control.sim.rig import RigOutputs, RigSimulator, SimRigParams

#: Second-order plants for the rig (SI: rad per N*m), none of them T0.
OTHER_PLANTS = {
    # 1.2 Hz, damping 0.12, minimum-phase zero at -30 rad/s.
    'min_phase_zero_1.2hz': ([1.894e-3, 0.0568], [1.0, 1.810, 56.85]),
    # Pole pair at 5 Hz, damping 0.03, non-minimum-phase zero at 80 rad/s.
    'pole_pair_5hz': ([-6.17e-3, 0.4935], [1.0, 1.885, 987.0]),
    # 3 Hz, damping 0.3, non-minimum-phase zero at 50 rad/s.
    'damped_3hz': ([-0.01421, 0.7106], [1.0, 11.31, 355.3]),
}


def identify(plant: TransferFunction, **overrides: object) -> tuple[FviSession, object, float]:
    """Default FVI on a rig with the default LVDT noise; the session, the fit, rig seconds."""
    params = from_flat(FviParams, overrides)
    rig = RigSimulator(SimRigParams(), plant)
    session = FviSession(params)
    rig_s = run_on_rig(session, rig)
    assert session.state == 'done', session.reason
    return session, fit_points(session.points, params.fit), rig_s


def check_second_order(fit: object, true: TransferFunction, coef_tol: float) -> None:
    """Every coefficient within coef_tol, pole frequency within 1 %, damping within 5 %."""
    got = np.r_[fit.tf.num, fit.tf.den[1:]]  # type: ignore[attr-defined]
    want = np.r_[true.num, true.den[1:]]
    rel = np.abs(got / want - 1)
    assert np.all(rel < coef_tol), rel
    (pole,) = fit.poles()  # type: ignore[attr-defined]
    wn = math.sqrt(true.den[2])
    assert pole.natural_frequency_hz * 2 * math.pi == pytest.approx(wn, rel=0.01)
    assert pole.damping == pytest.approx(true.den[1] / (2 * wn), rel=0.05)


def test_stepped_sine_identifies_t0_through_the_lvdts() -> None:
    paper = load_model(config_path('models/paper_t0.yaml'))
    session, fit, rig_s = identify(paper.si())
    check_second_order(fit, paper.si(), 0.02)
    model = fit.to_model('kN*m', 'deg')  # type: ignore[attr-defined]
    # In the paper's units, T0's five coefficients within 2 % (measured: 0.3 % or better).
    rel = np.abs(np.r_[model.tf.num, model.tf.den] / np.r_[paper.tf.num, paper.tf.den] - 1)
    assert np.all(rel < 0.02), rel
    assert len(session.points) == 20 and 300 < rig_s < 500
    # The uncertainties are honest: reduced chi-square near 1, coherence near 1.
    assert 0.5 < fit.chi2_reduced < 2.0  # type: ignore[attr-defined]
    assert min(p.coherence for p in session.points) > 0.9


@pytest.mark.parametrize('name', sorted(OTHER_PLANTS))
def test_stepped_sine_identifies_other_plants(name: str) -> None:
    true = TransferFunction.from_coefficients(*OTHER_PLANTS[name])
    _, fit, _ = identify(true)
    check_second_order(fit, true, 0.02)


def test_multisine_identifies_t0_in_far_less_rig_time() -> None:
    paper = load_model(config_path('models/paper_t0.yaml'))
    _, fit, rig_s = identify(paper.si(), excitation='multisine')
    check_second_order(fit, paper.si(), 0.02)
    assert rig_s < 60.0


def test_roll_limit_aborts_on_the_rig_and_the_moment_ramps_to_zero() -> None:
    # 20 N*m near T0's resonance gives about 9 deg of roll: the 3 deg limit stops it.
    paper = load_model(config_path('models/paper_t0.yaml'))
    params = FviParams(count=2, f_min_hz=2.0, f_max_hz=2.2, amplitude_nm=20.0,
                       roll_limit_deg=3.0, abort_ramp_s=0.5)
    rig = RigSimulator(SimRigParams(), paper.si())
    session = FviSession(params)
    samples: list[RigOutputs] = []
    run_on_rig(session, rig, observer=samples.append, tail_s=3.0)
    assert session.state == 'aborted' and 'beyond the limit 3 deg' in session.reason
    abort = next(e for e in session.drain_events() if e.kind == 'abort')
    t = np.array([s.t_ns for s in samples])
    d = np.array([s.disturbance_nm for s in samples])
    roll = np.degrees([s.roll_rad for s in samples])
    before = t <= abort.t_ns
    after = t > abort.t_ns + 0.5e9 + 5e6
    ramp = ~before & ~after
    assert np.max(np.abs(d[before])) > 5.0                  # it was exciting
    assert np.all(np.abs(np.diff(np.abs(d[ramp]))) < 20.0 * 0.005 / 0.5 + 1e-9)  # no step
    assert np.all(d[after] == 0.0)                          # zero after abort_ramp_s
    assert np.max(np.abs(roll)) < 1.5 * 3.0                 # it did not run away
    assert abs(roll[-1]) < 0.5 * np.max(np.abs(roll))       # and is dying out
    assert session.points == []                             # nothing half-measured is kept
