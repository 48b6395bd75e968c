"""Rigs nobody has identified: plants other than T0, and an FVI of one judged against its truth.

For the tests and ``bench/bench_fvi_unknown.py``: :data:`PLANTS` are second-order roll
plants (SI, rad per N·m) unlike the paper's T0 -- lightly and heavily damped, without a
zero, resonances at 0.5 and 6 Hz, gains from 0.2e-3 to 5e-3 rad per N·m -- and
:func:`identify` runs a sweep on the simulated rig (:class:`~his_control.sim.rig.RigSimulator`:
the default LVDT noise, the roll from the LVDT voltages) and fits its points by the node's
rule (every segment but the probe's, the points above the quality thresholds:
:mod:`his_control.core.fvi.quality`). :class:`Outcome` says how close the fit came: the
worst relative error of its frequency response over 0.1-10 Hz, the errors of its natural
frequency and damping, and the rig time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from his_control.core.errors import HisControlError
from his_control.core.fvi import (FviParams, FviSession, Resonance, amplitudes_by_stage,
                                  fit_candidates, fit_frf, passing, resonance)
from his_control.core.lti import TransferFunction
from his_control.core.model_io import load_model
from his_control.core.params import from_flat
from his_control.core.tf_fit import FitResult
from his_control.resources import config_path
from his_control.sim.fvi_harness import run_on_rig
from his_control.sim.rig import RigSimulator, SimRigParams

#: The band the frequency response is judged over (Hz).
BAND_HZ = (0.1, 10.0)


@dataclass(frozen=True)
class PlantCase:
    """``G(s) = k w_n^2 (1 - s / z) / (s^2 + 2 zeta w_n s + w_n^2)`` (rad per N·m): natural
    frequency ``f_n`` (Hz), damping ratio, static gain ``k`` (rad per N·m) and a real zero at
    ``s = z`` (rad/s; None: no zero)."""

    name: str
    what: str
    f_n_hz: float
    zeta: float
    dc_gain: float
    zero_rad_s: float | None = None

    def tf(self) -> TransferFunction:
        """The plant (SI)."""
        wn = 2.0 * math.pi * self.f_n_hz
        b0 = self.dc_gain * wn * wn
        b1 = 0.0 if self.zero_rad_s is None else -b0 / self.zero_rad_s
        return TransferFunction.from_coefficients([b1, b0], [1.0, 2.0 * self.zeta * wn, wn * wn])


#: The plants other than T0 (T0 itself: :func:`t0`).
PLANTS = (
    PlantCase('light', 'lightly damped, zero at +100 rad/s', 1.5, 0.01, 1.0e-3, 100.0),
    PlantCase('heavy', 'heavily damped, zero at -40 rad/s', 3.0, 0.7, 0.5e-3, -40.0),
    PlantCase('no_zero', 'no zero', 1.0, 0.1, 2.0e-3),
    PlantCase('low_0.5hz', 'resonance at 0.5 Hz, soft', 0.5, 0.05, 5.0e-3),
    PlantCase('high_6hz', 'resonance at 6 Hz, stiff, zero at +150 rad/s', 6.0, 0.03, 0.2e-3,
              150.0),
)


def t0() -> TransferFunction:
    """The paper's identified T0 (SI)."""
    return load_model(config_path('models/paper_t0.yaml')).si()


def plant(name: str) -> TransferFunction:
    """A plant of :data:`PLANTS` by name, or ``T0``."""
    if name == 'T0':
        return t0()
    for p in PLANTS:
        if p.name == name:
            return p.tf()
    raise KeyError(f'no plant {name!r}: T0 or {", ".join(p.name for p in PLANTS)}')


def natural(tf: TransferFunction) -> tuple[float, float]:
    """``(w_n, zeta)`` of a second-order plant."""
    den = np.asarray(tf.den, dtype=float) / float(tf.den[0])
    wn = math.sqrt(float(den[2]))
    return wn, float(den[1]) / (2.0 * wn)


def frf_error(fitted: TransferFunction, true: TransferFunction,
              band_hz: tuple[float, float] = BAND_HZ, n: int = 500) -> float:
    """Worst ``|G_fit / G_true - 1|`` over ``band_hz`` (``n`` log-spaced frequencies)."""
    w = 2.0 * np.pi * np.geomspace(band_hz[0], band_hz[1], n)
    return float(np.max(np.abs(fitted.freqresp(w) / true.freqresp(w) - 1.0)))


@dataclass
class Outcome:
    """One identification against the truth: the session, its fit and resonance (None if the
    sweep gave none), the worst FRF error over 0.1-10 Hz, the natural frequency's and
    damping's relative errors, the rig time (s) and each stage's moments (N·m)."""

    session: FviSession
    fit: FitResult | None
    resonance: Resonance | None
    frf_error: float
    wn_error: float
    zeta_error: float
    rig_s: float
    amplitudes: dict[str, list[float]]
    why: str = ''


def identify(true: TransferFunction, overrides: dict[str, object] | None = None,
             seed: int = 1) -> Outcome:
    """Run an FVI (``overrides`` of :class:`FviParams`, e.g. ``{'ranging.enabled': True}``)
    on the simulated rig with ``true`` as its plant and LVDT noise seed ``seed``; judge the
    fit by the node's rule against ``true``."""
    params = from_flat(FviParams, overrides or {})
    session = FviSession(params)
    rig = RigSimulator(from_flat(SimRigParams, {'lvdt.seed': seed}), true)
    rig_s = run_on_rig(session, rig)
    amplitudes = amplitudes_by_stage(session.plan)
    if session.state != 'done':
        return Outcome(session, None, None, math.nan, math.nan, math.nan, rig_s, amplitudes,
                       f'{session.state}: {session.reason}')
    try:
        fit = fit_frf(passing(fit_candidates(session.points), params.fit), params.fit)
    except HisControlError as exc:
        return Outcome(session, None, None, math.nan, math.nan, math.nan, rig_s, amplitudes,
                       str(exc))
    res = resonance(fit)
    wn, zeta = natural(true)
    return Outcome(session, fit, res, frf_error(fit.tf, true),
                   res.wn_rad_s / wn - 1.0 if res else math.nan,
                   res.zeta / zeta - 1.0 if res else math.nan, rig_s, amplitudes)
