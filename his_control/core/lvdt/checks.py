"""The LVDT driver's sanity checks: which readings may be published, which are faults.

A reading is a voltage and the time it was sampled (integer nanoseconds, passed in: nothing
here reads a clock). :class:`LvdtChecker` calibrates it and decides whether it may be
published or is a fault: the generic :class:`his_control.core.sample_checks.SampleChecker`
with the LVDT's limits (both ends of the range are ``out_of_stroke``, no ``unreadable``).

Fault classes (:data:`FAULTS`), checked in this order on every reading:

``time_backwards``
    the sample time is earlier than the previous one (a clock jump, a reordered message).
``nan``, ``inf``
    the voltage is not a finite number.
``out_of_stroke``
    ``|v| > calibration.full_scale_v`` (the ADC cannot read that) or ``|z| > stroke_m``.
``spike``
    ``z`` jumps by more than ``spike_threshold_m`` from the previous reading *and* from the last
    sane one. Comparing with both drops an isolated outlier (the reading after it is close to
    the last sane one again) and accepts a genuine level change (the readings after it are
    close to each other), which must then pass the recovery like any fault.
``stuck``
    no change bigger than ``stuck_tolerance_m`` for ``stuck_time_s``: a live LVDT always shows
    its electrical noise, a frozen ADC, cable or bridge repeats one value.
``dropout``
    no reading at all for ``dropout_timeout_s`` (found by :meth:`LvdtChecker.poll`).

A fault stops publishing. After it (and at start) the next ``recovery_samples`` sane readings
are withheld and publishing resumes with the one after, so a burst of up to
``recovery_samples`` consecutive outliers never reaches the output.
"""
from __future__ import annotations

from dataclasses import dataclass

from his_control.core.lvdt.calibration import Calibration
from his_control.core.lvdt.params import LvdtDriverParams
from his_control.core.sample_checks import CheckLimits, SampleChecker, SampleVerdict


#: Every fault class the checker reports, in the order of the checks.
FAULTS = ('time_backwards', 'nan', 'inf', 'out_of_stroke', 'spike', 'stuck', 'dropout')
#: Faults that are dropped readings of a sensor that otherwise works: a warning, not an error.
TRANSIENT_FAULTS = ('spike', 'time_backwards')


@dataclass(frozen=True)
class LvdtVerdict(SampleVerdict):
    """What became of one reading.

    ``status`` is ``'ok'`` (publish ``z_m``), ``'withheld'`` (sane, but the sensor is still
    recovering or starting) or the fault class of the reading (:data:`FAULTS`).
    ``z_m`` (m) is set only when ``status`` is ``'ok'``: it is always finite and in stroke.
    """

    @property
    def z_m(self) -> float | None:
        """The displacement (m) to publish, or None."""
        return self.value


def lvdt_limits(params: LvdtDriverParams) -> CheckLimits:
    """The generic checker's limits for one LVDT."""
    return CheckLimits(lo=-params.stroke_m, hi=params.stroke_m,
                       full_scale_v=params.calibration.full_scale_v,
                       spike_threshold=params.spike_threshold_m,
                       stuck_tolerance=params.stuck_tolerance_m,
                       stuck_time_s=params.stuck_time_s,
                       dropout_timeout_s=params.dropout_timeout_s,
                       recovery_samples=params.recovery_samples,
                       below='out_of_stroke', above='out_of_stroke')


class LvdtChecker(SampleChecker):
    """Classifies readings of one LVDT and decides what may be published.

    ``state`` is ``'startup'`` until the first readings have passed the recovery,
    ``'ok'`` while publishing, else the fault class that stopped publishing; ``active`` says
    whether that fault is still present (False while recovering). ``counts`` has one counter
    per fault class: readings rejected, and for ``dropout`` the episodes (a dropout needs a
    reading before it; ``silent`` says that none has come for ``dropout_timeout_s``).
    """

    def __init__(self, params: LvdtDriverParams, start_ns: int) -> None:
        """Start with no reading; ``start_ns`` is where the first dropout wait begins."""
        self.params = params
        self.calibration = Calibration(params.calibration)
        super().__init__(lvdt_limits(params), self.calibration.to_m, start_ns, FAULTS)

    def reconfigure(self, params: LvdtDriverParams) -> None:
        """Take new parameters; the reading history restarts (its metres may have changed)."""
        self.params = params
        self.calibration = Calibration(params.calibration)
        self.set_limits(lvdt_limits(params), self.calibration.to_m)

    @property
    def last_z_m(self) -> float | None:
        """The last sane displacement (m)."""
        return self.last_value

    def update(self, volts: float, stamp_ns: int, received_ns: int | None = None) -> LvdtVerdict:
        """Check one reading: ``volts`` (V) sampled at ``stamp_ns``.

        ``received_ns`` is when it arrived on the clock :meth:`poll` is called with (the
        sample time if not given): sample stamps may come from another clock (a DAQ, the sim).
        """
        verdict = super().update(volts, stamp_ns, received_ns)
        return LvdtVerdict(verdict.status, verdict.value)
