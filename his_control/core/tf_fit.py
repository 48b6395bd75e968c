"""Fit a continuous-time transfer function to complex frequency-response points.

Model, numerator order ``m``, denominator order ``n`` (``m <= n``), monic denominator::

    G(s) = (b_m s^m + ... + b_0) / (s^n + a_{n-1} s^{n-1} + ... + a_0)

Data: angular frequencies ``w_i`` (rad/s, shape (N,)), complex responses ``G_i`` (N,) and,
optionally, their complex standard uncertainties ``u_i`` (N,; rms of ``|G_i - G(j w_i)|``).

Steps, all in the scaled variable ``s' = s / w_s`` (``w_s`` the geometric mean of the
frequencies) so that the columns ``s'^k`` are of order one and the linear systems are well
conditioned:

1. Levy: minimise ``sum_i |v_i (B(s_i) - G_i A(s_i))|^2`` -- linear in the coefficients;
2. Sanathanan-Koerner: repeat 1. with ``v_i = w_i / |A_prev(s_i)|``, which converges to the
   weighted output error (Levy alone over-weights high frequencies by ``|A|``);
3. nonlinear least squares (``scipy.optimize.least_squares``) on the output error
   ``r_i = v_i (B/A(s_i) - G_i)`` (``error='complex'``) or on the log error
   ``r_i = v_i |G_i| log(B/A(s_i) / G_i)`` (``error='log'``: log-magnitude and phase), with
   the analytic Jacobian.

Weights ``v_i``: ``sqrt(2) / u_i`` (``weighting='uncertainty'``, the maximum-likelihood choice for
complex Gaussian errors), ``1 / |G_i|`` (``'relative'``) or 1 (``'none'``). The result
reports the rms relative complex error ``sqrt(mean |G(j w_i) / G_i - 1|^2)``, the poles with
their natural frequencies and damping, the DC gain, the coefficients' covariance
``(J^T J)^-1 chi2_red`` (linearised at the solution; ``FitResult.cov``) and their standard
uncertainties, the square roots of its diagonal. :meth:`FitResult.to_model` gives the project's
:class:`~his_control.core.model_io.PlantModel`, metrics in ``extra``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.optimize
from numpy.typing import NDArray

from his_control.core.errors import ConfigError, ModelError
from his_control.core.lti import TransferFunction
from his_control.core.model_io import INPUT_UNITS, OUTPUT_UNITS, PlantModel
from his_control.core.params import Params, param

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

FIT_ERRORS = ('complex', 'log')
WEIGHTINGS = ('uncertainty', 'relative', 'none')


@dataclass(frozen=True)
class FitParams(Params):
    """Model orders and options of the transfer-function fit."""

    num_order: int = param(1, 'numerator order (zeros)', lo=0, hi=20)
    den_order: int = param(2, 'denominator order (poles)', lo=1, hi=20)
    error: str = param('complex', 'nonlinear fit on the complex output error or on the '
                       'log error (log-magnitude and phase)', choices=FIT_ERRORS)
    weighting: str = param('uncertainty', 'point weights: 1/standard uncertainty, '
                           '1/|G| (relative) or none', choices=WEIGHTINGS)
    sk_iterations: int = param(30, 'Sanathanan-Koerner iterations before the nonlinear fit',
                               lo=0, hi=1000)
    max_evaluations: int = param(2000, 'nonlinear least squares: most function evaluations',
                                 lo=10, hi=1000000)
    min_coherence: float = param(0.3, 'a model is written only if every point has at least '
                                 'this coherence (a noise-only line averages 1/periods)',
                                 lo=0.0, hi=1.0)
    min_snr_db: float = param(3.0, 'and at least this signal-to-noise, 20 log10(|G| / u(G)) '
                              '(dB; a line of noise alone averages about -1 dB, no rig at all '
                              'gave -6 dB)', lo=-100.0, hi=200.0)
    allow_unstable: bool = param(False, 'write a model whose poles are not all in the open '
                                 'left half-plane (refused by default)')
    allow_overparameterised: bool = param(False, 'write a model with more coefficients than '
                                          'the points can check (2 N < 1.5 p; refused by '
                                          'default)')

    def check(self) -> None:
        if self.num_order > self.den_order:
            raise ConfigError(f'num_order={self.num_order} exceeds den_order='
                              f'{self.den_order}: the model would be improper')

    @property
    def n_parameters(self) -> int:
        """Free real coefficients: m + 1 in the numerator, n in the monic denominator."""
        return self.num_order + 1 + self.den_order

    def overparameterised(self, n_points: int) -> str:
        """Why ``n_points`` complex points cannot check a fit of these orders; '' if they can.

        N points are 2 N real equations; a fit of p coefficients is over-parameterised when
        they leave fewer residual degrees of freedom than half the coefficients
        (``2 N - p < p / 2``): it then follows the noise (extra pole-zero pairs, often
        unstable) instead of the plant.
        """
        p = self.n_parameters
        if 4 * n_points >= 3 * p:
            return ''
        return (f'orders {self.num_order}/{self.den_order} have {p} coefficients, more than '
                f'{n_points} point(s) can check (need at least {(3 * p + 3) // 4} points)')


@dataclass(frozen=True)
class PoleInfo:
    """One pole (or the upper one of a complex pair): rad/s, Hz, damping ratio."""

    pole: complex
    natural_frequency_hz: float
    damping: float


@dataclass(frozen=True)
class FitResult:
    """The fitted model (in the data's units) and how well it fits.

    ``cov`` (p, p): covariance of the free coefficients in the order
    ``[b_m .. b_0, a_{n-1} .. a_0]`` (``tf.num`` then ``tf.den[1:]``, data units), linearised
    at the solution and scaled by the reduced chi-square; ``num_std`` and ``den_std`` are the
    square roots of its diagonal (``den_std[0]``, the monic 1, is exact).
    """

    tf: TransferFunction
    params: FitParams
    rms_rel_error: float
    max_rel_error: float
    chi2_reduced: float
    n_points: int
    evaluations: int
    converged: bool
    num_std: tuple[float, ...]
    den_std: tuple[float, ...]
    cov: FloatArray = field(default_factory=lambda: np.zeros((0, 0)), compare=False)

    def poles(self) -> list[PoleInfo]:
        """Poles sorted by natural frequency; a complex pair is listed once (Im > 0)."""
        out = []
        for p in sorted(self.tf.poles(), key=lambda z: (abs(z), -z.imag)):
            if p.imag < -1e-12 * max(abs(p), 1.0):
                continue
            wn = abs(p)
            out.append(PoleInfo(complex(p), wn / (2.0 * math.pi),
                                -p.real / wn if wn > 0 else float('nan')))
        return out

    def metrics(self, scale: float = 1.0) -> dict[str, Any]:
        """Plain-type summary for a model file's ``extra``; gains multiplied by ``scale``."""
        return {
            'fit_rms_rel_error': float(self.rms_rel_error),
            'fit_max_rel_error': float(self.max_rel_error),
            'fit_chi2_reduced': float(self.chi2_reduced),
            'fit_points': int(self.n_points),
            'fit_orders': [self.params.num_order, self.params.den_order],
            'fit_error': self.params.error,
            'fit_weighting': self.params.weighting,
            'fit_converged': bool(self.converged),
            'num_std': [float(v * scale) for v in self.num_std],
            'den_std': [float(v) for v in self.den_std],
            'poles_re_im': [[float(p.pole.real), float(p.pole.imag)] for p in self.poles()],
            'natural_frequencies_hz': [float(p.natural_frequency_hz) for p in self.poles()],
            'damping': [float(p.damping) for p in self.poles()],
            'dc_gain': float(self.tf.dc_gain() * scale),
            'stable': bool(self.tf.is_stable()),
        }

    def to_model(self, input_unit: str = 'N*m', output_unit: str = 'rad',
                 data_units: tuple[str, str] = ('N*m', 'rad'),
                 extra: dict[str, Any] | None = None) -> PlantModel:
        """The fit as a model file object in ``output_unit`` per ``input_unit``.

        ``data_units`` are the (input, output) units the points were given in (SI by default).
        The fit metrics and coefficient uncertainties go to ``extra`` in the same units.
        """
        for unit, table in ((input_unit, INPUT_UNITS), (data_units[0], INPUT_UNITS)):
            if unit not in table:
                raise ModelError(f'input unit {unit!r} unknown; use one of {", ".join(table)}')
        for unit, table in ((output_unit, OUTPUT_UNITS), (data_units[1], OUTPUT_UNITS)):
            if unit not in table:
                raise ModelError(f'output unit {unit!r} unknown; use one of {", ".join(table)}')
        # Gain in the data's units -> SI -> the requested units.
        to_si = OUTPUT_UNITS[data_units[1]] / INPUT_UNITS[data_units[0]]
        scale = to_si * INPUT_UNITS[input_unit] / OUTPUT_UNITS[output_unit]
        doc = self.metrics(scale)
        doc.update(extra or {})
        return PlantModel(self.tf.scaled(scale), input_unit, output_unit, doc)


def _check_data(omega: FloatArray, g: ComplexArray, std: FloatArray | None,
                params: FitParams) -> None:
    if omega.ndim != 1 or g.shape != omega.shape:
        raise ModelError(f'omega {omega.shape} and response {g.shape} must be 1-D and alike')
    need = params.n_parameters // 2 + 1
    if omega.size < need:
        raise ModelError(f'{omega.size} point(s) cannot fix {params.n_parameters} '
                         f'coefficients (orders {params.num_order}/{params.den_order}): '
                         f'need at least {need} points')
    if not (np.all(np.isfinite(omega)) and np.all(np.isfinite(g))):
        raise ModelError('frequencies and responses must be finite')
    if np.any(omega <= 0.0):
        raise ModelError('frequencies must be positive (rad/s)')
    if np.unique(omega).size != omega.size:
        raise ModelError('frequencies must be distinct')
    if np.any(g == 0.0):
        raise ModelError('a response of exactly zero cannot be fitted (no signal)')
    if std is not None:
        if std.shape != omega.shape:
            raise ModelError(f'std {std.shape} must match omega {omega.shape}')
        if not np.all(np.isfinite(std)) or np.any(std <= 0.0):
            raise ModelError('standard uncertainties must be finite and positive')


def _weights(g: ComplexArray, std: FloatArray | None, weighting: str) -> FloatArray:
    if weighting == 'uncertainty':
        if std is None:
            raise ConfigError("weighting='uncertainty' needs the points' standard "
                              "uncertainties; use 'relative' without them")
        # u is the rms of the complex error: each of Re, Im has u / sqrt(2), so these weights
        # make every real residual of unit variance and chi2_reduced about 1 when u is right.
        return math.sqrt(2.0) / std
    if weighting == 'relative':
        return 1.0 / np.abs(g)
    return np.ones(g.size)


def _vander(s: ComplexArray, order: int) -> ComplexArray:
    """Columns s^0 .. s^order, shape (N, order + 1)."""
    return s[:, None] ** np.arange(order + 1)[None, :]


def _linear_step(s: ComplexArray, g: ComplexArray, v: FloatArray, m: int,
                 n: int) -> tuple[FloatArray, FloatArray]:
    """One weighted Levy solve: b (m+1,), a (n,) ascending powers, leading a_n = 1."""
    vb = _vander(s, m)
    va = _vander(s, n)
    # v (B - G A) = 0 with A = s^n + sum_{k<n} a_k s^k:  v B - v G sum a_k s^k = v G s^n.
    cols = np.hstack([vb, -g[:, None] * va[:, :n]]) * v[:, None]
    rhs = v * g * va[:, n]
    M = np.vstack([cols.real, cols.imag])
    r = np.concatenate([rhs.real, rhs.imag])
    norms = np.linalg.norm(M, axis=0)
    norms[norms == 0.0] = 1.0
    x, *_ = np.linalg.lstsq(M / norms, r, rcond=None)
    x = x / norms
    return x[:m + 1], x[m + 1:]


def _evaluate(theta: FloatArray, s: ComplexArray, m: int,
              n: int) -> tuple[ComplexArray, ComplexArray, ComplexArray, ComplexArray]:
    """Model B/A at s, and the Vandermonde columns and A, B values used by the Jacobian."""
    b = theta[:m + 1]
    a = np.concatenate([theta[m + 1:], [1.0]])
    vb = _vander(s, m)
    va = _vander(s, n)
    B = vb @ b
    A = va @ a
    return B / A, B, A, va


def fit_tf(omega_rad_s: FloatArray, response: ComplexArray, std: FloatArray | None = None,
           params: FitParams | None = None) -> FitResult:
    """Fit ``G(s)`` of orders ``params.num_order / den_order`` to the points (module doc).

    ``omega_rad_s`` (N,) rad/s, ``response`` (N,) complex, ``std`` (N,) complex standard
    uncertainties (needed for ``weighting='uncertainty'``). Raises ModelError for unusable
    data (too few, non-finite or duplicate points) and ConfigError for bad options.
    """
    params = params or FitParams()
    omega = np.asarray(omega_rad_s, dtype=float)
    g = np.asarray(response, dtype=complex)
    sd = None if std is None else np.asarray(std, dtype=float)
    _check_data(omega, g, sd, params)
    m, n = params.num_order, params.den_order
    v = _weights(g, sd, params.weighting)
    w_s = float(np.exp(np.mean(np.log(omega))))
    s = 1j * omega / w_s

    b, a = _linear_step(s, g, v, m, n)
    for _ in range(params.sk_iterations):
        a_full = np.concatenate([a, [1.0]])
        den = np.abs(_vander(s, n) @ a_full)
        if not np.all(np.isfinite(den)) or np.any(den == 0.0):
            break  # a pole on a data frequency: keep the last good estimate
        b_new, a_new = _linear_step(s, g, v / den, m, n)
        step = np.linalg.norm(np.r_[b_new - b, a_new - a]) / max(
            float(np.linalg.norm(np.r_[b, a])), 1e-300)
        b, a = b_new, a_new
        if step < 1e-13:
            break
    theta0 = np.concatenate([b, a])

    log_error = params.error == 'log'
    v_res = v * np.abs(g) if log_error else v

    def residual(theta: FloatArray) -> FloatArray:
        model, *_ = _evaluate(theta, s, m, n)
        if log_error:
            e = v_res * np.log(model / g)
        else:
            e = v_res * (model - g)
        return np.concatenate([e.real, e.imag])

    def jacobian(theta: FloatArray) -> FloatArray:
        model, B, A, va = _evaluate(theta, s, m, n)
        d_b = _vander(s, m) / A[:, None]                 # dG/db_k = s^k / A
        d_a = -(model / A)[:, None] * va[:, :n]          # dG/da_k = -B s^k / A^2
        d = np.hstack([d_b, d_a])
        if log_error:
            d = d / model[:, None]                       # d log G = dG / G
        d = d * v_res[:, None]
        return np.vstack([d.real, d.imag])

    sol = scipy.optimize.least_squares(
        residual, theta0, jac=jacobian, method='lm', x_scale='jac', ftol=1e-15, xtol=1e-15,
        gtol=1e-15, max_nfev=params.max_evaluations)
    theta = sol.x if np.all(np.isfinite(sol.x)) else theta0
    if np.sum(residual(theta) ** 2) > np.sum(residual(theta0) ** 2):
        theta = theta0  # the linear estimate was better: keep it (rare, flat cost)
    r = residual(theta)
    dof = max(2 * omega.size - params.n_parameters, 1)
    chi2_red = float(np.sum(r ** 2) / dof)
    J = jacobian(theta)
    try:
        cov = np.linalg.pinv(J.T @ J) * max(chi2_red, np.finfo(float).tiny)
    except np.linalg.LinAlgError:
        cov = np.full((theta.size, theta.size), np.nan)
    std_scaled = np.sqrt(np.clip(np.diag(cov), 0.0, None))

    # Undo the frequency scaling: with s' = s / w_s, multiplying B' and A' by w_s^n makes the
    # denominator monic in s, so b_k = b'_k w_s^(n-k), a_k = a'_k w_s^(n-k).
    scale_b = w_s ** (n - np.arange(m + 1))
    scale_a = w_s ** (n - np.arange(n))
    b_s = theta[:m + 1] * scale_b
    a_s = theta[m + 1:] * scale_a
    num = b_s[::-1]
    den = np.concatenate([[1.0], a_s[::-1]])
    # The covariance of the unscaled coefficients, in the order of tf.num then tf.den[1:].
    scale = np.r_[scale_b, scale_a]
    order = np.r_[np.arange(m, -1, -1), m + 1 + np.arange(n - 1, -1, -1)]
    cov_out = (cov * np.outer(scale, scale))[np.ix_(order, order)]
    tf = TransferFunction.from_coefficients(num, den)
    model = tf.freqresp(omega)
    rel = np.abs(model / g - 1.0)
    return FitResult(
        tf=tf, params=params, rms_rel_error=float(np.sqrt(np.mean(rel ** 2))),
        max_rel_error=float(np.max(rel)), chi2_reduced=chi2_red, n_points=int(omega.size),
        evaluations=int(sol.nfev), converged=bool(sol.success),
        num_std=tuple(float(x) for x in (std_scaled[:m + 1] * scale_b)[::-1]),
        den_std=(0.0,) + tuple(float(x) for x in (std_scaled[m + 1:] * scale_a)[::-1]),
        cov=cov_out)
