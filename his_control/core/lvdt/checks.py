"""The LVDT driver's sanity checks: which readings may be published, which are faults.

A reading is a voltage and the time it was sampled (integer nanoseconds, passed in: nothing
here reads a clock). :class:`LvdtChecker` calibrates it and decides whether it may be
published or is a fault.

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

import math
from dataclasses import dataclass

from his_control.core.lvdt.calibration import Calibration
from his_control.core.lvdt.params import LvdtDriverParams
from his_control.core.units import NS


#: Every fault class the checker reports, in the order of the checks.
FAULTS = ('time_backwards', 'nan', 'inf', 'out_of_stroke', 'spike', 'stuck', 'dropout')
#: Faults that are dropped readings of a sensor that otherwise works: a warning, not an error.
TRANSIENT_FAULTS = ('spike', 'time_backwards')


@dataclass(frozen=True)
class LvdtVerdict:
    """What became of one reading.

    ``status`` is ``'ok'`` (publish ``z_m``), ``'withheld'`` (sane, but the sensor is still
    recovering or starting) or the fault class of the reading (:data:`FAULTS`).
    ``z_m`` (m) is set only when ``status`` is ``'ok'``: it is always finite and in stroke.
    """

    status: str
    z_m: float | None = None

    @property
    def ok(self) -> bool:
        """True when the reading is to be published."""
        return self.status == 'ok'


class LvdtChecker:
    """Classifies readings of one LVDT and decides what may be published.

    ``state`` is ``'startup'`` until the first readings have passed the recovery,
    ``'ok'`` while publishing, else the fault class that stopped publishing; ``active`` says
    whether that fault is still present (False while recovering). ``counts`` has one counter
    per fault class: readings rejected, and for ``dropout`` the episodes (a dropout needs a
    reading before it; ``silent`` says that none has come for ``dropout_timeout_s``).
    """

    def __init__(self, params: LvdtDriverParams, start_ns: int) -> None:
        """Start with no reading; ``start_ns`` is where the first dropout wait begins."""
        self.counts: dict[str, int] = {f: 0 for f in FAULTS}
        self.received = 0
        self.published = 0
        self.last_volts: float | None = None
        self.last_z_m: float | None = None
        self._last_rx_ns = int(start_ns)
        self._last_stamp_ns: int | None = None
        self._in_dropout = False
        self.silent = False
        self.reconfigure(params)

    def reconfigure(self, params: LvdtDriverParams) -> None:
        """Take new parameters; the reading history restarts (its metres may have changed)."""
        self.params = params
        self.calibration = Calibration(params.calibration)
        self._stuck_ns = int(round(params.stuck_time_s * NS))
        self._dropout_ns = int(round(params.dropout_timeout_s * NS))
        self._forget()
        self.state = 'startup'
        self.active = False
        self.recovery_left = params.recovery_samples

    def _forget(self) -> None:
        self._prev_z: float | None = None     # the previous reading in stroke, whatever it was
        self._good_z: float | None = None     # the last sane reading
        self._anchor_z: float | None = None   # start of the current run without change
        self._anchor_ns = 0

    @property
    def fault(self) -> str | None:
        """The fault class that stopped publishing (None while publishing or starting)."""
        return self.state if self.state in FAULTS else None

    def update(self, volts: float, stamp_ns: int, received_ns: int | None = None) -> LvdtVerdict:
        """Check one reading: ``volts`` (V) sampled at ``stamp_ns``.

        ``received_ns`` is when it arrived on the clock :meth:`poll` is called with (the
        sample time if not given): sample stamps may come from another clock (a DAQ, the sim).
        """
        stamp_ns = int(stamp_ns)
        self.received += 1
        self._last_rx_ns = stamp_ns if received_ns is None else int(received_ns)
        self._in_dropout = False
        self.silent = False
        self.last_volts = volts
        if self._last_stamp_ns is not None and stamp_ns < self._last_stamp_ns:
            # Adopt the new time line: the readings after a clock jump are compared with it.
            self._last_stamp_ns = stamp_ns
            self._anchor_z = None
            return self._reject('time_backwards')
        self._last_stamp_ns = stamp_ns
        if math.isnan(volts):
            return self._reject('nan')
        if math.isinf(volts):
            return self._reject('inf')
        p = self.params
        if abs(volts) > p.calibration.full_scale_v:
            return self._reject('out_of_stroke')
        z = self.calibration.to_m(volts)
        if not abs(z) <= p.stroke_m:
            return self._reject('out_of_stroke')
        thr = p.spike_threshold_m
        refs = [r for r in (self._prev_z, self._good_z) if r is not None]
        self._prev_z = z
        if refs and all(abs(z - r) > thr for r in refs):
            return self._reject('spike')
        if self._anchor_z is None or abs(z - self._anchor_z) > p.stuck_tolerance_m:
            self._anchor_z, self._anchor_ns = z, stamp_ns
        elif stamp_ns - self._anchor_ns >= self._stuck_ns:
            return self._reject('stuck')
        self._good_z = z
        self.last_z_m = z
        self.active = False
        if self.state != 'ok':
            if self.recovery_left > 0:
                self.recovery_left -= 1
                return LvdtVerdict('withheld')
            self.state = 'ok'
        self.published += 1
        return LvdtVerdict('ok', z)

    def poll(self, now_ns: int) -> str | None:
        """Check for a dropout at ``now_ns``: ``'dropout'`` while no reading came for too long."""
        if int(now_ns) - self._last_rx_ns <= self._dropout_ns:
            return None
        if self.received == 0:
            # Nothing ever came (a source not started yet, or a wrong one): reported as such
            # by the diagnostics, not counted as a dropout of a sensor that worked.
            self.silent = True
            return None
        if not self._in_dropout:
            self._in_dropout = True
            self.counts['dropout'] += 1
            self._enter('dropout')
            # The frame moved unseen: the history says nothing about the next reading.
            self._forget()
        return 'dropout'

    def _reject(self, fault: str) -> LvdtVerdict:
        self.counts[fault] += 1
        self._enter(fault)
        return LvdtVerdict(fault)

    def _enter(self, fault: str) -> None:
        self.state = fault
        self.active = True
        self.recovery_left = self.params.recovery_samples
