"""Realisation and exact discretisation against scipy.signal, on T0 and other plants."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal as sig

from his_control.core.errors import ModelError
from his_control.core.lti import (TransferFunction, observability_form, simulate, step_peak,
                                  van_loan_q, zoh)

T0_NUM = [-97.64, 10630.0]
T0_DEN = [1.0, 1.547, 176.7]


@pytest.mark.parametrize('num,den', [
    (T0_NUM, T0_DEN),
    ([2.0, -3.0, 50.0], [1.0, 4.0, 30.0, 40.0]),            # third order, one zero pair
    ([1.5, 0.2, 9.0], [1.0, 0.8, 16.0]),                     # biproper: direct feed-through
    ([5.0], [2.0, 6.0]),                                     # first order, non-monic den
])
def test_observability_form_has_the_transfer_function(num: list[float], den: list[float]) -> None:
    tf = TransferFunction.from_coefficients(num, den)
    ss = observability_form(tf)
    n, d = sig.ss2tf(ss.A, ss.B, ss.C, ss.D)
    ref_n, ref_d = sig.normalize(num, den)
    np.testing.assert_allclose(d, ref_d, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.trim_zeros(n[0], 'f'), np.trim_zeros(ref_n, 'f'),
                               rtol=1e-10, atol=1e-10)
    assert ss.C[0, 0] == 1.0 and not ss.C[0, 1:].any()


def test_zoh_matches_scipy_cont2discrete() -> None:
    ss = observability_form(TransferFunction.from_coefficients(T0_NUM, T0_DEN))
    phi, gam = zoh(ss.A, ss.B, 1e-3)
    ref = sig.cont2discrete((ss.A, ss.B, ss.C, ss.D), 1e-3, method='zoh')
    np.testing.assert_allclose(phi, ref[0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(gam, ref[1], rtol=1e-12, atol=1e-14)


def test_t0_step_and_free_response_match_scipy_to_1e6() -> None:
    tf = TransferFunction.from_coefficients(T0_NUM, T0_DEN)
    ss = observability_form(tf)
    dt = 1e-3
    t = np.arange(8001) * dt
    y, _ = simulate(ss, np.ones_like(t), dt)
    _, y_ref = sig.step((T0_NUM, T0_DEN), T=t)
    np.testing.assert_allclose(y[:, 0], y_ref, atol=1e-6 * np.max(np.abs(y_ref)), rtol=0)
    # Free response from a roll angle with zero rate: x = [phi0, 0].
    y_free, _ = simulate(ss, np.zeros_like(t), dt, x0=np.array([1.0, 0.0]))
    ref_sys = sig.StateSpace(np.array([[0.0, 1.0], [-176.7, -1.547]]), np.zeros((2, 1)),
                             np.array([[1.0, 0.0]]), np.zeros((1, 1)))
    _, y_free_ref, _ = sig.lsim(ref_sys, np.zeros_like(t), t, X0=[1.0, 0.0])
    np.testing.assert_allclose(y_free[:, 0], y_free_ref, atol=1e-6, rtol=0)


def test_step_peak_of_t0() -> None:
    peak, t_peak = step_peak(TransferFunction.from_coefficients(T0_NUM, T0_DEN))
    t = np.linspace(0, 2, 200001)
    _, y_ref = sig.step((T0_NUM, T0_DEN), T=t)
    assert peak == pytest.approx(float(np.max(y_ref)), rel=1e-5)
    assert t_peak == pytest.approx(float(t[np.argmax(y_ref)]), abs=2e-3)
    assert peak == pytest.approx(110.62, abs=0.01)   # DESIGN.md: T0's unit step peaks at 110.6


@pytest.mark.parametrize('num,den,match', [
    ([1.0, 2.0, 3.0], [1.0, 2.0], 'improper'),
    ([1.0], [0.0, 0.0], 'all zeros'),
    ([0.0], [1.0, 2.0], 'no gain'),
    ([1.0], [3.0], 'order 1 or more'),
    ([float('nan')], [1.0, 1.0], 'finite'),
])
def test_bad_transfer_functions_are_refused(num: list[float], den: list[float],
                                            match: str) -> None:
    with pytest.raises(ModelError, match=match):
        TransferFunction.from_coefficients(num, den)


def test_freqresp_and_poles_of_t0() -> None:
    tf = TransferFunction.from_coefficients(T0_NUM, T0_DEN)
    w = np.array([0.5, 13.27, 60.0])
    _, h_ref = sig.freqs(T0_NUM, T0_DEN, worN=w)
    np.testing.assert_allclose(tf.freqresp(w), h_ref, rtol=1e-12)
    p = tf.poles()
    assert np.allclose(sorted(p.imag), [-13.2698, 13.2698], atol=1e-3)
    assert np.allclose(p.real, -0.7735, atol=1e-4)


# --- discretisation -------------------------------------------------------------------------

def test_van_loan_matches_closed_forms() -> None:
    a, q, dt = 3.0, 2.5, 0.2
    got = van_loan_q(np.array([[-a]]), np.array([[q]]), dt)[0, 0]
    assert got == pytest.approx(q * (1.0 - math.exp(-2.0 * a * dt)) / (2.0 * a), rel=1e-12)
    # Double integrator driven on its rate: Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]].
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    Qc = np.array([[0.0, 0.0], [0.0, q]])
    dt = 7.0   # long: takes the doubling path (||A|| dt > 1)
    expected = q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
    np.testing.assert_allclose(van_loan_q(A, Qc, dt), expected, rtol=1e-11)


def test_van_loan_long_step_stays_finite_and_converges() -> None:
    a, q = 200.0, 1.0   # stiff: e^{a dt} overflows a single Van Loan exponential
    got = van_loan_q(np.array([[-a]]), np.array([[q]]), 10.0)[0, 0]
    assert got == pytest.approx(q / (2.0 * a), rel=1e-10)
