"""The jump test: is the newest stretch of innovations explained by a step of d?

A drop test is a sudden step of the disturbance moment d that its random walk cannot follow
at once (and the T0 plant, zero at +109 rad/s, first rolls the rig the wrong way for 18 ms).
So at every measurement the filter also tests the hypothesis that d stepped by an unknown
``nu`` right after one of the measurements of the last ``jump_window_s`` (the generalised
likelihood ratio test of Willsky and Jones, here with the prior ``nu ~ N(0, sigma_J^2)``,
``sigma_J = initial_disturbance_sigma_nm``: a Bayes factor). A step at ``theta`` adds
``G_k nu`` to the innovation of every later measurement k; the signature ``G_k = H (a_k -
b_k)`` follows from the true state's deviation (``a = e_d`` at theta, then ``a <- Phi a``) and
the filter's reaction to it (``b = 0``, ``b <- Phi b``, after a fused measurement ``b <- b + K
G``). Over the m measurements since theta, with ``beta = sum G y / S``, ``c = sum G^2 / S``,
``q = sum y^2 / S``::

    2 ln BF = beta^2 / (c + sigma_J^-2) - ln(1 + sigma_J^2 c) - sum_rejected max(0, NIS - k^2)
    nu_hat  = beta / (c + sigma_J^-2),      r = q - 2 nu_hat beta + nu_hat^2 c  (residual)

The last term prices a measurement the gate rejected as a possible outlier: without a jump it
costs ``k^2 = jump_outlier_sigma^2``, not its NIS, so a short burst of outliers is no evidence
of a jump (a drop's evidence comes from measurements the gate accepts). A jump is declared at
the onset with the largest Bayes factor among those with ``2 ln BF >= jump_sigma^2``, at
least ``jump_confirm_s`` and two measurements since the onset, and a residual that a step
explains: ``r`` within the chi-square bound with m - 1 degrees of freedom at the gate's tail
probability ``P(chi2_1 > gate_sigma^2)``. The confirmation time must exceed the wrong-way
start: within it a later onset fits the step with the wrong sign (a negative step first
rolls the rig up), and a burst of spikes looks like the start of a large step. A spike or a
burst of spikes is refused (no step of d makes the roll jump and come back), and so is a
lasting sensor step (no step of d makes the roll step).
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import scipy.stats
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class JumpBank:
    """Step hypotheses for d, one per onset in the jump window (module docstring).

    Row i: d steps by ``nu`` right after the measurement at ``t_ns[i]``. ``a`` (N, n_x) is the
    true state's deviation per unit ``nu``, ``b`` (N, n_x) the filter estimate's, and
    ``beta`` (1/(N·m)), ``c`` (1/(N·m)^2), ``q``, ``excess``, ``m`` (N,) the sums over the
    measurements since the onset: ``sum G y / S``, ``sum G^2 / S``, ``sum y^2 / S``, the NIS
    of rejected ones beyond the outlier cost, and their number; ``G = H (a - b)``
    (rad/(N·m)) is the innovation signature. Rows are kept oldest first in preallocated
    arrays, so adding one and dropping the oldest cost no copy of the others.
    """

    _BETA, _C, _Q, _EXCESS, _M = range(5)

    def __init__(self, direction: FloatArray, H: FloatArray, capacity: int = 64) -> None:
        """``direction`` (n_x,): the state change of a unit step (e_d); ``H`` (1, n_x)."""
        self._e_d = np.array(direction, dtype=float)
        self._h = np.array(H[0], dtype=float)
        n = self._e_d.size
        self._a = np.zeros((capacity, n))
        self._b = np.zeros((capacity, n))
        self._sums = np.zeros((capacity, 5))
        self._t = np.zeros(capacity, dtype=np.int64)
        self._lo = 0
        self._hi = 0

    def clear(self) -> None:
        """No hypotheses."""
        self._lo = self._hi = 0

    def __len__(self) -> int:
        return self._hi - self._lo

    @property
    def t_ns(self) -> NDArray[np.int64]:
        """Onset stamps (ns), oldest first, shape (N,)."""
        return self._t[self._lo:self._hi]

    @property
    def m(self) -> NDArray[np.int64]:
        """Measurements since each onset, shape (N,)."""
        return self._sums[self._lo:self._hi, self._M].astype(np.int64)

    def observe(self, phi: FloatArray, y: float, s: float, gain: FloatArray | None,
                excess: float = 0.0) -> None:
        """A measurement: the filter's transition since the previous one ``phi`` (n_x, n_x),
        its prior innovation ``y`` (rad) of variance ``s`` (rad^2), its gain (n_x,) if fused,
        and for a rejected one ``excess``, the part of its NIS that the no-jump hypothesis
        does not pay (to it the measurement may be an outlier).
        """
        lo, hi = self._lo, self._hi
        if lo == hi:
            return
        a = self._a[lo:hi] @ phi.T
        b = self._b[lo:hi] @ phi.T
        g = (a - b) @ self._h
        sums = self._sums[lo:hi]
        sums[:, self._BETA] += g * (y / s)
        sums[:, self._C] += g * g / s
        sums[:, self._Q] += y * y / s
        sums[:, self._EXCESS] += excess
        sums[:, self._M] += 1.0
        if gain is not None:
            b += np.outer(g, gain)
        self._a[lo:hi] = a
        self._b[lo:hi] = b

    def add_onset(self, t_ns: int) -> None:
        """A new hypothesis: the step right after the newest measurement, at ``t_ns``."""
        if self._hi == self._t.size:
            n = len(self)
            if 2 * n > self._t.size:     # full: twice the room
                self._a = np.concatenate([self._a, np.zeros_like(self._a)])
                self._b = np.concatenate([self._b, np.zeros_like(self._b)])
                self._sums = np.concatenate([self._sums, np.zeros_like(self._sums)])
                self._t = np.concatenate([self._t, np.zeros_like(self._t)])
            for arr in (self._a, self._b, self._sums, self._t):
                arr[:n] = arr[self._lo:self._hi]
            self._lo, self._hi = 0, n
        i = self._hi
        self._a[i] = self._e_d
        self._b[i] = 0.0
        self._sums[i] = 0.0
        self._t[i] = t_ns
        self._hi += 1

    def drop_oldest(self, k: int) -> None:
        """Forget the ``k`` oldest hypotheses (their onsets left the window)."""
        self._lo = min(self._lo + max(k, 0), self._hi)

    def evidence(self, sigma_nm: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Per hypothesis: ``2 ln BF``, the step ``nu_hat`` (N·m) and the residual ``r``.

        The Bayes factor is against no jump, with the prior ``nu ~ N(0, sigma_nm^2)`` and
        rejected measurements priced as outliers (less ``excess``); shapes (N,).
        """
        sums = self._sums[self._lo:self._hi]
        beta, c, q = sums[:, self._BETA], sums[:, self._C], sums[:, self._Q]
        prec = 1.0 / sigma_nm ** 2
        lbf2 = beta ** 2 / (c + prec) - np.log1p(c / prec) - sums[:, self._EXCESS]
        nu = beta / (c + prec)
        resid = q - 2.0 * nu * beta + nu * nu * c
        return lbf2, nu, resid

    def detect(self, sigma_nm: float, threshold: float, latest_onset_ns: int,
               bounds: Callable[[NDArray[np.int64]], FloatArray]) -> int | None:
        """The row of the most likely step with its onset no later than ``latest_onset_ns``,
        at least two measurements since, ``2 ln BF >= threshold`` and a residual within
        ``bounds(m - 1)``; None if there is none."""
        lbf2, _nu, resid = self.evidence(sigma_nm)
        m = self.m
        ok = (m >= 2) & (self.t_ns <= latest_onset_ns) & (lbf2 >= threshold)
        if not np.any(ok):
            return None
        ok &= resid <= bounds(np.maximum(m - 1, 0))
        if not np.any(ok):
            return None
        return int(np.argmax(np.where(ok, lbf2, -np.inf)))


class ResidualBounds:
    """Chi-square bounds on a step's residual at the gate's tail probability, cached.

    ``bounds(gate_sigma, dof)``: per ``dof`` (>= 1) the value a chi-square variable with
    that many degrees of freedom exceeds with probability ``P(chi2_1 > gate_sigma^2)``.
    """

    def __init__(self) -> None:
        self._bounds = np.zeros(0)
        self._gate = math.nan

    def __call__(self, gate_sigma: float, dof: NDArray[np.int64]) -> FloatArray:
        need = int(dof.max(initial=0)) + 1
        if self._gate != gate_sigma or self._bounds.size < need:
            tail = math.erfc(gate_sigma / math.sqrt(2.0))     # P(chi2_1 > gate^2)
            size = max(need, 2 * self._bounds.size, 64)
            bounds = np.full(size, math.inf)
            if tail > 0.0:                                    # else every residual passes
                bounds[1:] = scipy.stats.chi2.isf(tail, np.arange(1, size))
            bounds[0] = 0.0
            self._bounds = np.where(np.isnan(bounds), math.inf, bounds)
            self._gate = gate_sigma
        return self._bounds[dof]
