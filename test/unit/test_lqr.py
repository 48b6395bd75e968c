"""LQR design: closed forms, python-control, the paper's structure, stability."""
from __future__ import annotations

import math

import control
import numpy as np
import pytest

from his_control.core.errors import ConfigError, ModelError
from his_control.core.lqr import (LqrDesignParams, augmented_model, design_lqr, lqr_gain,
                                  q_matrix)
from his_control.core.lti import TransferFunction
from his_control.core.model_io import load_model
from his_control.resources import config_path


@pytest.fixture(scope='module')
def t0_si() -> TransferFunction:
    return load_model(config_path('models/paper_t0.yaml')).si()


@pytest.mark.parametrize('a,b,q,r', [(-1.0, 2.0, 3.0, 0.5), (2.0, 1.0, 10.0, 1.0),
                                     (0.0, 0.3, 1e5, 1.0)])
def test_scalar_lqr_matches_closed_form(a: float, b: float, q: float, r: float) -> None:
    # 2 a P - P^2 b^2 / r + q = 0  ->  P = r (a + sqrt(a^2 + b^2 q / r)) / b^2
    p_exact = r * (a + math.sqrt(a * a + b * b * q / r)) / (b * b)
    K, P = lqr_gain(np.array([[a]]), np.array([[b]]), np.array([[q]]), np.array([[r]]))
    assert P[0, 0] == pytest.approx(p_exact, rel=1e-10)
    assert K[0, 0] == pytest.approx(b * p_exact / r, rel=1e-10)


@pytest.mark.parametrize('preset', ['moderate', 'aggressive'])
@pytest.mark.parametrize('units', ['paper', 'si'])
def test_scipy_and_python_control_agree(t0_si: TransferFunction, preset: str,
                                        units: str) -> None:
    params = LqrDesignParams(preset=preset, design_units=units)
    design = design_lqr(t0_si, params)
    K_ref, _, poles_ref = control.lqr(design.model.A, design.model.B, design.Q, design.R)
    np.testing.assert_allclose(design.K, np.asarray(K_ref).ravel(), rtol=1e-6)
    np.testing.assert_allclose(np.sort_complex(design.poles), np.sort_complex(poles_ref),
                               rtol=1e-6)


@pytest.mark.parametrize('preset,q44', [('moderate', 1e5), ('aggressive', 1e7)])
def test_last_gain_is_sqrt_q44_and_loop_is_stable(t0_si: TransferFunction, preset: str,
                                                  q44: float) -> None:
    design = design_lqr(t0_si, LqrDesignParams(preset=preset))
    assert abs(design.K[-1]) == pytest.approx(math.sqrt(q44), rel=1e-6)   # paper eq. 8, 10
    assert np.all(design.poles.real < 0)
    assert design.model.state_names == ('x_a', 'x2', 'x1', 'int_x1')


def test_gains_in_paper_units_match_the_design_card(t0_si: TransferFunction) -> None:
    # DESIGN.md: g*km = 1.3e-3 kN*m/rad gives [11.96, 3.08, -14.51, 316.23] with w = d + g x_a.
    # The rig's sign is w = d - g x_a, which flips the signs of the plant and integral gains.
    k = design_lqr(t0_si, LqrDesignParams(preset='moderate')).K
    np.testing.assert_allclose(np.abs(k), [11.96, 3.08, 14.51, 316.23], rtol=0.01)
    k = design_lqr(t0_si, LqrDesignParams(preset='aggressive')).K
    np.testing.assert_allclose(np.abs(k), [35.54, 29.90, 153.42, 3162.28], rtol=0.01)


def test_si_gains_reproduce_the_design_units_command(t0_si: TransferFunction) -> None:
    design = design_lqr(t0_si, LqrDesignParams(preset='aggressive'))
    z_si = np.array([0.01, 0.02, 0.05, 0.003])    # x_a m, x2, x1 rad, int rad*s
    assert float(design.K_si @ z_si) == pytest.approx(float(design.K @ (design.model.S @ z_si)))


def test_closed_loop_peaks_near_the_papers_identified_loops(t0_si: TransferFunction) -> None:
    w = np.logspace(-1, 2, 20000)
    to_paper = 180.0 / math.pi * 1000.0            # rad/(N*m) -> deg/(kN*m)
    open_peak = np.max(np.abs(t0_si.freqresp(w))) * to_paper
    assert open_peak == pytest.approx(10 ** (54.35 / 20), rel=0.01)
    for preset, paper_peak in (('moderate', 276.0), ('aggressive', 110.0)):
        cl = design_lqr(t0_si, LqrDesignParams(preset=preset)).disturbance_to_roll()
        assert cl.is_stable()
        assert np.max(np.abs(cl.freqresp(w))) * to_paper == pytest.approx(paper_peak, rel=0.03)
        assert abs(cl.dc_gain()) < 1e-9 * abs(t0_si.dc_gain())   # integral: no steady roll


def test_stable_for_random_plants() -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        wn = rng.uniform(3.0, 60.0)
        zeta = rng.uniform(0.02, 0.7)
        dc = rng.uniform(2e-4, 5e-3)
        zero = rng.uniform(-0.05, 0.05)       # either side: minimum or non-minimum phase
        plant = TransferFunction.from_coefficients(
            [dc * wn ** 2 * zero, dc * wn ** 2], [1.0, 2 * zeta * wn, wn ** 2])
        for preset in ('moderate', 'aggressive'):
            design = design_lqr(plant, LqrDesignParams(preset=preset))
            assert np.all(design.poles.real < 0)


def test_custom_q_and_refusals(t0_si: TransferFunction) -> None:
    p = LqrDesignParams(preset='custom', q_diag=[1.0, 1.0, 1e3, 1e5])
    assert design_lqr(t0_si, p).K == pytest.approx(design_lqr(t0_si, LqrDesignParams()).K)
    with pytest.raises(ConfigError, match='4 states'):
        q_matrix(LqrDesignParams(preset='custom', q_diag=[1.0, 2.0]), 4)
    with pytest.raises(ConfigError, match='needs q_diag'):
        LqrDesignParams(preset='custom')
    with pytest.raises(ConfigError, match='>= 0'):
        LqrDesignParams(preset='custom', q_diag=[1.0, -1.0, 1.0, 1.0])
    # a plant with a zero at s = 0 cancels the roll integral: uncontrollable
    with pytest.raises(ModelError, match='not controllable'):
        design_lqr(TransferFunction.from_coefficients([1.0, 0.0], [1.0, 1.0, 100.0]),
                   LqrDesignParams())
    with pytest.raises(ModelError, match='strictly proper'):
        augmented_model(TransferFunction.from_coefficients([1.0, 0.0, 1.0], [1.0, 1.0, 1.0]),
                        LqrDesignParams())


def test_lqg_loop_obeys_the_separation_principle(t0_si: TransferFunction) -> None:
    import scipy.linalg
    from his_control.core.lqr import lqg_loop
    params = LqrDesignParams(preset='moderate')
    design = design_lqr(t0_si, params)
    Qc = np.diag([1e-6, 1e-4, 100.0])
    loop = lqg_loop(design, t0_si, params, Qc, 1e-10, estimate_disturbance=True)
    from his_control.core.lti import observability_form
    p = observability_form(t0_si)
    Ae = np.zeros((3, 3))
    Ae[:2, :2] = p.A
    Ae[:2, 2] = p.B[:, 0]
    Ce = np.array([[1.0, 0.0, 0.0]])
    observer = scipy.linalg.eigvals(Ae - np.outer(loop.L, Ce[0]))
    expected = np.sort_complex(np.concatenate([design.poles, observer]))
    np.testing.assert_allclose(np.sort_complex(loop.poles), expected, rtol=1e-6, atol=1e-6)
    assert np.all(observer.real < 0)
    cl = loop.disturbance_to_roll()
    assert abs(cl.dc_gain()) < 1e-9 * abs(t0_si.dc_gain())


def test_design_command_writes_its_figures(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from his_control.analysis.lqr_design import main
    assert main(['--out', str(tmp_path)]) == 0
    assert (tmp_path / 'lqr_bode.png').stat().st_size > 10000
    assert (tmp_path / 'lqr_poles.png').stat().st_size > 10000
    assert main(['--model', str(tmp_path / 'missing.yaml'), '--out', str(tmp_path)]) == 2
