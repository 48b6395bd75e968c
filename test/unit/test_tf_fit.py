"""Transfer-function fit: exact recovery, noise within its reported uncertainty, refusals."""
from __future__ import annotations

import math

import numpy as np
import pytest

from his_control.core.errors import ConfigError, ModelError
from his_control.core.lti import TransferFunction
from his_control.core.model_io import PlantModel, dump_model, load_model
from his_control.core.params import from_flat
from his_control.core.tf_fit import FitParams, fit_tf
from his_control.resources import config_path

OMEGA = 2 * np.pi * np.geomspace(0.1, 10.0, 20)

#: Second-order plants (num, den) of different resonance, damping and zero.
PLANTS = {
    # The paper's T0 (deg per kN*m): 2.11 Hz, damping 0.058, non-minimum-phase zero at 109 rad/s.
    't0': ((-97.64, 10630.0), (1.0, 1.547, 176.7)),
    # Minimum-phase zero at -25 rad/s, 3.18 Hz, damping 0.15.
    'min_phase_zero': ((2.0, 50.0), (1.0, 6.0, 400.0)),
    # Pole pair at 5 Hz, damping 0.02, zero at -60 rad/s.
    'pole_pair_5hz': ((15.0, 900.0), (1.0, 2 * 0.02 * 10 * math.pi, (10 * math.pi) ** 2)),
    # Nearly critically damped (0.95) with a slow non-minimum-phase zero at 10 rad/s.
    'damped_nmp_zero': ((-3.0, 30.0), (1.0, 12.0, 40.0)),
}


def coefficients(tf: TransferFunction) -> np.ndarray:
    """num then den without its leading 1: the free coefficients of a monic model."""
    return np.r_[tf.num, tf.den[1:]]


def noisy(g: np.ndarray, rel: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Complex Gaussian noise of rms ``rel |g|`` (u = that rms), seeded."""
    rng = np.random.default_rng(seed)
    std = rel * np.abs(g)
    e = (rng.standard_normal(g.size) + 1j * rng.standard_normal(g.size)) / math.sqrt(2)
    return g + std * e, std


@pytest.mark.parametrize('name', sorted(PLANTS))
@pytest.mark.parametrize('error', ['complex', 'log'])
def test_noiseless_points_give_the_plant_to_1e_6(name: str, error: str) -> None:
    true = TransferFunction.from_coefficients(*PLANTS[name])
    fit = fit_tf(OMEGA, true.freqresp(OMEGA), params=FitParams(error=error,
                                                               weighting='relative'))
    rel = np.abs(coefficients(fit.tf) / coefficients(true) - 1)
    assert np.max(rel) < 1e-6, rel
    assert fit.rms_rel_error < 1e-9
    assert fit.converged


def test_noiseless_with_uncertainty_weights_and_no_zero() -> None:
    # A plant without a zero fitted with num_order 0; uncertainty weights (any positive u).
    true = TransferFunction.from_coefficients([987.0], [1.0, 3.14, 987.0])
    g = true.freqresp(OMEGA)
    fit = fit_tf(OMEGA, g, 0.01 * np.abs(g), FitParams(num_order=0))
    assert np.max(np.abs(coefficients(fit.tf) / coefficients(true) - 1)) < 1e-6


def test_fourth_order_closed_loop_is_recovered() -> None:
    # The paper's T_m (eq. 11): the same fit identifies closed loops (figures 7 and 8).
    true = TransferFunction.from_coefficients([-472000.0, 8555.0],
                                              [1.0, 55.65, 540.9, 11140.0, 43880.0])
    w = 2 * np.pi * np.geomspace(0.1, 10.0, 30)
    fit = fit_tf(w, true.freqresp(w), params=FitParams(den_order=4, weighting='relative'))
    assert np.max(np.abs(coefficients(fit.tf) / coefficients(true) - 1)) < 1e-6


def test_reported_poles_frequencies_damping_and_dc_gain() -> None:
    true = TransferFunction.from_coefficients(*PLANTS['t0'])
    fit = fit_tf(OMEGA, true.freqresp(OMEGA), params=FitParams(weighting='relative'))
    (pole,) = fit.poles()
    wn = math.sqrt(176.7)
    assert pole.natural_frequency_hz == pytest.approx(wn / (2 * math.pi), rel=1e-9)
    assert pole.damping == pytest.approx(1.547 / (2 * wn), rel=1e-9)       # 0.0582
    assert pole.pole.imag > 0
    m = fit.metrics()
    assert m['dc_gain'] == pytest.approx(10630 / 176.7, rel=1e-9)
    assert m['stable'] is True and m['fit_orders'] == [1, 2]


@pytest.mark.parametrize('name', sorted(PLANTS))
def test_noisy_points_within_stated_bound(name: str) -> None:
    # 1 % complex noise on 20 points: every coefficient within 5 of its reported standard
    # uncertainties and within 5 % (the bound the tests state; T0's b1 is the loosest, ~2 %).
    true = TransferFunction.from_coefficients(*PLANTS[name])
    g, std = noisy(true.freqresp(OMEGA), 0.01, seed=7)
    fit = fit_tf(OMEGA, g, std)
    err = coefficients(fit.tf) - coefficients(true)
    sd = np.r_[fit.num_std, fit.den_std[1:]]
    assert np.all(np.abs(err) < 5 * sd), (err, sd)
    assert np.max(np.abs(err / coefficients(true))) < 0.05
    assert 0.3 < fit.chi2_reduced < 2.0              # the weights 1/u match the noise
    assert 0.003 < fit.rms_rel_error < 0.03          # about the 1 % noise itself


def test_reported_uncertainty_matches_the_scatter() -> None:
    # Monte Carlo over 40 seeds: coefficient errors divided by their reported std have an rms
    # near 1 (0.7..1.4 for 40 samples).
    true = TransferFunction.from_coefficients(*PLANTS['t0'])
    g0 = true.freqresp(OMEGA)
    z = []
    for seed in range(40):
        g, std = noisy(g0, 0.01, seed)
        fit = fit_tf(OMEGA, g, std)
        sd = np.r_[fit.num_std, fit.den_std[1:]]
        z.append((coefficients(fit.tf) - coefficients(true)) / sd)
    rms = np.sqrt(np.mean(np.square(z), axis=0))
    assert np.all((rms > 0.7) & (rms < 1.4)), rms


def test_model_file_in_paper_units_round_trips(tmp_path: object) -> None:
    paper = load_model(config_path('models/paper_t0.yaml'))
    si = paper.si()
    fit = fit_tf(OMEGA, si.freqresp(OMEGA), params=FitParams(weighting='relative'))
    model = fit.to_model('kN*m', 'deg')
    assert model.input_unit == 'kN*m' and model.output_unit == 'deg'
    np.testing.assert_allclose(coefficients(model.tf), coefficients(paper.tf), rtol=1e-6)
    assert model.extra['dc_gain'] == pytest.approx(10630 / 176.7, rel=1e-6)
    path = tmp_path / 'model.yaml'  # type: ignore[operator]
    dump_model(model, path)
    back = load_model(path)
    np.testing.assert_allclose(coefficients(back.si()), coefficients(si), rtol=1e-12)
    assert back.extra['fit_rms_rel_error'] < 1e-9
    si_model = fit.to_model()
    assert isinstance(si_model, PlantModel) and si_model.input_unit == 'N*m'
    np.testing.assert_allclose(coefficients(si_model.tf), coefficients(si), rtol=1e-6)


@pytest.mark.parametrize('n_points', [0, 1, 2])
def test_too_few_points_are_refused(n_points: int) -> None:
    true = TransferFunction.from_coefficients(*PLANTS['t0'])
    w = OMEGA[:n_points]
    with pytest.raises(ModelError, match='need at least 3 points'):
        fit_tf(w, true.freqresp(w), params=FitParams(weighting='relative'))


@pytest.mark.parametrize('values,match', [
    ({'fit.num_order': 3, 'fit.den_order': 2}, 'improper'),
    ({'fit.den_order': 0}, 'at least 1'),
    ({'fit.num_order': -1}, 'at least 0'),
    ({'fit.error': 'quadratic'}, 'one of'),
    ({'fit.weighting': 'magic'}, 'one of'),
])
def test_bad_orders_and_options_are_refused(values: dict[str, object], match: str) -> None:
    from his_control.core.fvi import FviParams
    with pytest.raises(ConfigError, match=match):
        from_flat(FviParams, values)


def test_bad_data_are_refused() -> None:
    true = TransferFunction.from_coefficients(*PLANTS['t0'])
    g = true.freqresp(OMEGA)
    p = FitParams(weighting='relative')
    bad_g = g.copy()
    bad_g[3] = np.nan
    with pytest.raises(ModelError, match='finite'):
        fit_tf(OMEGA, bad_g, params=p)
    with pytest.raises(ModelError, match='positive'):
        fit_tf(-OMEGA, g, params=p)
    with pytest.raises(ModelError, match='distinct'):
        fit_tf(np.r_[OMEGA, OMEGA[:1]], np.r_[g, g[:1]], params=p)
    with pytest.raises(ModelError, match='alike'):
        fit_tf(OMEGA, g[:-1], params=p)
    with pytest.raises(ModelError, match='positive'):
        fit_tf(OMEGA, g, np.zeros(g.size))
    with pytest.raises(ConfigError, match='uncertainties'):
        fit_tf(OMEGA, g, None, FitParams(weighting='uncertainty'))
