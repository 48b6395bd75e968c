"""How well a fit knows the plant: the resonance and the response, with standard uncertainties.

Both by linearisation of the fit's coefficient covariance ``C`` (:attr:`FitResult.cov`,
``(J^T J)^-1`` at the solution scaled by the reduced chi-square, so a model that does not
fit the points within their uncertainties widens it): a quantity ``q(theta)`` of the
coefficients has ``u(q)^2 = g C g^T`` with ``g = dq/dtheta`` at the fit.

Why linearisation and not a Monte-Carlo over the points' uncertainties: it costs one small
matrix product, so the sweep can judge its resonance after every refinement pass while it
runs, and where it matters (the uncertainties a refinement ends with, well below 1 % of the
natural frequency and a few % of the damping) ``q`` is linear over the spread of ``theta``,
so the second-order terms it drops are far below the first. It is checked against the
spread over repeated noisy identifications in ``test/unit/test_fvi_ranging.py``.

* Resonance: with two poles, ``w_n = sqrt(a0)`` and ``zeta = a1 / (2 sqrt(a0))`` (also for
  two real poles, ``zeta >= 1``); with more, the least damped complex pair ``p``:
  ``w_n = |p|``, ``zeta = -Re p / |p|``, and ``dp/da_k = -p^k / A'(p)`` (a simple root of
  ``A(s) = s^n + sum a_k s^k``).
* Response: ``dG/db_k = s^k / A``, ``dG/da_k = -G s^k / A`` at ``s = j w``;
  ``u(G)^2 = E|dG|^2 = Re(g C g^H)``, the rms of the complex error, as the points' ``std``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from his_control.core.tf_fit import FitResult

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


@dataclass(frozen=True)
class Resonance:
    """A resonance: natural frequency (rad/s) and damping ratio, each with its standard
    uncertainty (k = 1, from the linearised fit covariance; NaN when it has none)."""

    wn_rad_s: float
    zeta: float
    wn_std: float
    zeta_std: float

    @property
    def f_hz(self) -> float:
        """Natural frequency (Hz)."""
        return self.wn_rad_s / (2.0 * math.pi)

    @property
    def f_std_hz(self) -> float:
        """Its standard uncertainty (Hz)."""
        return self.wn_std / (2.0 * math.pi)

    @property
    def wn_rel(self) -> float:
        """Relative standard uncertainty of the natural frequency, u(w_n) / w_n."""
        return self.wn_std / self.wn_rad_s

    @property
    def zeta_rel(self) -> float:
        """Relative standard uncertainty of the damping ratio, u(zeta) / |zeta|."""
        return self.zeta_std / abs(self.zeta) if self.zeta != 0.0 else math.inf

    @property
    def decay_s_inv(self) -> float:
        """Decay rate of its free response, ``zeta w_n`` (1/s)."""
        return self.zeta * self.wn_rad_s


def _propagate(grad: FloatArray, cov: FloatArray) -> float:
    if cov.shape != (grad.size, grad.size) or not np.all(np.isfinite(cov)):
        return math.nan
    return math.sqrt(max(float(grad @ cov @ grad), 0.0))


def resonance_parts(fit: FitResult) -> tuple[float, float, FloatArray, FloatArray] | None:
    """``(w_n, zeta, dw_n/dtheta, dzeta/dtheta)`` of the fit's resonance (module doc), the
    gradients for the coefficients in ``FitResult.cov``'s order; None when it has none (one
    pole, no complex pair among three or more, or ``a0 <= 0`` for two)."""
    den = np.asarray(fit.tf.den, dtype=float)
    n = den.size - 1
    m1 = len(fit.tf.num)
    p = m1 + n
    g_wn = np.zeros(p)
    g_zeta = np.zeros(p)
    if n < 2:
        return None
    if n == 2:
        a1, a0 = float(den[1]), float(den[2])
        if a0 <= 0.0:
            return None
        wn = math.sqrt(a0)
        zeta = a1 / (2.0 * wn)
        g_wn[m1 + 1] = 1.0 / (2.0 * wn)                 # d w_n / d a0
        g_zeta[m1] = 1.0 / (2.0 * wn)                   # d zeta / d a1
        g_zeta[m1 + 1] = -zeta / (2.0 * a0)             # d zeta / d a0
        return wn, zeta, g_wn, g_zeta
    pairs = [z for z in np.roots(den) if z.imag > 1e-12 * max(abs(z), 1.0)]
    if not pairs:
        return None
    pole = complex(min(pairs, key=lambda z: -z.real / abs(z)))
    wn = abs(pole)
    x, y = pole.real, pole.imag
    # dp/da_k = -p^k / A'(p) for the coefficients den[1:] = a_{n-1} .. a_0.
    d_a = -pole ** np.arange(n - 1, -1, -1) / np.polyval(np.polyder(den), pole)
    dwn_dx, dwn_dy = x / wn, y / wn
    dz_dx, dz_dy = -y * y / wn ** 3, x * y / wn ** 3
    g_wn[m1:] = dwn_dx * d_a.real + dwn_dy * d_a.imag
    g_zeta[m1:] = dz_dx * d_a.real + dz_dy * d_a.imag
    return wn, -x / wn, g_wn, g_zeta


def resonance(fit: FitResult) -> Resonance | None:
    """The fit's resonance with its standard uncertainties (module doc); None when it has
    none (:func:`resonance_parts`)."""
    parts = resonance_parts(fit)
    if parts is None:
        return None
    wn, zeta, g_wn, g_zeta = parts
    cov = np.asarray(fit.cov, dtype=float)
    return Resonance(wn, zeta, _propagate(g_wn, cov), _propagate(g_zeta, cov))


def response_gradient(fit: FitResult, omega_rad_s: FloatArray) -> ComplexArray:
    """``dG(j w)/dtheta`` (N, p) for the coefficients in ``FitResult.cov``'s order."""
    s = 1j * np.asarray(omega_rad_s, dtype=float)
    num = np.asarray(fit.tf.num, dtype=float)
    den = np.asarray(fit.tf.den, dtype=float)
    m, n = num.size - 1, den.size - 1
    A = np.polyval(den, s)
    G = np.polyval(num, s) / A
    d_b = s[:, None] ** np.arange(m, -1, -1)[None, :] / A[:, None]
    d_a = -(G / A)[:, None] * s[:, None] ** np.arange(n - 1, -1, -1)[None, :]
    out: ComplexArray = np.hstack([d_b, d_a])
    return out


def response_std(fit: FitResult, omega_rad_s: FloatArray) -> FloatArray:
    """Standard uncertainty (complex rms) of the fitted response at ``omega_rad_s`` (N,)."""
    grad = response_gradient(fit, omega_rad_s)
    cov = np.asarray(fit.cov, dtype=float)
    if cov.shape != (grad.shape[1], grad.shape[1]) or not np.all(np.isfinite(cov)):
        return np.full(grad.shape[0], math.nan)
    var = np.real(np.sum((grad @ cov) * np.conj(grad), axis=1))
    out: FloatArray = np.sqrt(np.clip(var, 0.0, None))
    return out
