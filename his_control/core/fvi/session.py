"""The sweep as a pure state machine, driven with time stamps (integer ns).

``command(t)`` gives the moment to apply, ``on_roll(t, roll)`` takes measurements and checks the
safety limit, ``drain_events()`` says what happened. A node or a simulation loop drives it.

With ``ranging`` or ``refine`` enabled the sweep runs in stages (:mod:`.stages`): when every
segment so far is estimated the session asks its :class:`~.stages.StagePlanner` for the next
stage and replaces ``plan`` by a new plan holding the old segments and the new ones, times
from the same ``plan_start_ns``. So ``plan`` always holds every segment that ran (and those
still to run), and which of their points are fitted follows from their kinds alone
(:func:`~.excitation.fitted`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from his_control.core.units import NS
from his_control.core.errors import ConfigError, HisControlError, SampleError
from his_control.core.fvi.excitation import ExcitationPlan, extended
from his_control.core.fvi.params import FviParams
from his_control.core.fvi.phasors import FrfPoint, Signal, estimate_segment
from his_control.core.fvi.stages import StagePlanner, stage_of

IDLE, WAITING, RUNNING, ABORTING, ABORTED, DONE = (
    'idle', 'waiting', 'running', 'aborting', 'aborted', 'done')


@dataclass(frozen=True)
class FviEvent:
    """Something the driver should tell: kind, when (ns), level ('info', 'warn', 'error')."""

    kind: str
    t_ns: int
    level: str
    message: str


@dataclass(frozen=True)
class FviProgress:
    """Where the sweep is: segment n of N (1-based; 0 before the first), time left (s),
    the stage of the segment (probe, sweep, refine; '' before the first)."""

    state: str
    segment: int
    segments: int
    f_hz: float
    amplitude_nm: float
    time_left_s: float
    points: int
    reason: str
    peak_roll_deg: float
    stage: str = ''


class FviSession:
    """One identification run, pure: feed it times and measurements, apply what it returns.

    States: idle -> waiting (for a fresh roll measurement) -> running -> done; from waiting or
    running, a roll beyond ``roll_limit_deg``, a lost roll measurement or :meth:`abort` lead to
    aborting (the moment ramps linearly to zero over ``abort_ramp_s``) -> aborted.
    Records: ``moment`` (the FRF's input: the commands held, or a measured moment), ``roll``
    (rad), ``commands`` (what was commanded, held); ``points`` the estimates so far.
    ``roll_source``, ``moment_source``: where the roll and a measured moment come from (a
    topic), named in the abort reasons (empty: not named). ``plan``: the first stage's
    (default: the probe with ranging, else the sweep ``params`` describe); ``planner``
    decides the stages after it (module doc).
    """

    def __init__(self, params: FviParams, plan: ExcitationPlan | None = None, *,
                 roll_source: str = '', moment_source: str = '') -> None:
        self.params = params
        self._roll_on = f' on {roll_source}' if roll_source else ''
        self._moment_on = f' on {moment_source}' if moment_source else ''
        self.planner = StagePlanner(params)
        self.plan = plan if plan is not None else self.planner.first_plan()
        if not self.plan.segments:
            raise ConfigError('the excitation plan is empty')
        self.state = IDLE
        self.reason = ''
        self.points: list[FrfPoint] = []
        if params.input_source == 'commanded':
            self.moment = Signal('held')
        else:
            self.moment = Signal('sampled' if params.input_sampling == 'point' else 'hold_before')
        self.roll = Signal('sampled')
        self.commands = Signal('held')
        self.start_ns: int | None = None
        self.plan_start_ns: int | None = None
        self._events: list[FviEvent] = []
        self._limit_rad = math.radians(params.roll_limit_deg)
        self._now = 0
        self._segment = -1
        self._pending = 0
        self._last_roll_ns: int | None = None
        self._last_input_ns: int | None = None
        self.abort_ns: int | None = None
        self._abort_from = 0.0
        self._last_u = 0.0
        self._peak_roll = 0.0
        self._seg_peak = params.amplitude_nm
        self._listeners = 0 if params.min_subscribers > 0 else None

    # --- driving ---------------------------------------------------------------------------
    def start(self, t_ns: int) -> None:
        """Begin: wait for a fresh roll measurement and the subscribers, then excite."""
        if self.state != IDLE:
            raise ConfigError(f'the sweep cannot start from state {self.state}')
        self.start_ns = self._now = t_ns
        self.state = WAITING
        need = self.params.min_subscribers
        self._emit('waiting', 'info', 'waiting for a roll measurement' + (
            f' and {need} subscriber(s) of the moment' if need else ''))

    def set_subscribers(self, count: int) -> None:
        """How many subscribers the published moment has now (the driver's matched count).

        The sweep excites only once ``min_subscribers`` listen; fewer while it excites abort
        it (the ramp runs for whoever still listens): a rig that is gone is not identified.
        """
        if self._listeners is None:
            return
        self._listeners = int(count)
        need = self.params.min_subscribers
        if self.state == RUNNING and count < need:
            self.abort(self._now, f'the moment has {count} subscriber(s), fewer than '
                       f'min_subscribers={need}: the rig stopped listening')

    def abort(self, t_ns: int, reason: str, ramp: bool = True) -> None:
        """Stop exciting: ramp the moment to zero over ``abort_ramp_s`` and say why.

        ``ramp=False`` stops at once (the moment is zero from now): the driver can no longer
        command, e.g. a node being deactivated.
        """
        if self.state == ABORTING and not ramp:
            self._stop(t_ns)
            return
        if self.state not in (WAITING, RUNNING):
            return
        t_ns = max(int(t_ns), self._now)
        self._now = t_ns
        self.reason = reason
        self.abort_ns = t_ns
        self._abort_from = self._last_u
        self.state = ABORTING
        self._emit('abort', 'error', f'sweep aborted: {reason}')
        if not ramp or self.params.abort_ramp_s <= 0.0 or self._abort_from == 0.0:
            self._stop(t_ns)

    def command(self, t_ns: int) -> float:
        """The roll moment (N·m) to apply from ``t_ns`` until the next call."""
        t_ns = max(int(t_ns), self._now)
        self._now = t_ns
        was_active = self.state in (RUNNING, ABORTING)
        if self.state == WAITING:
            self._try_begin(t_ns)
        u = 0.0
        if self.state == RUNNING and self.plan_start_ns is not None:
            timeout = self.params.roll_timeout_s * NS
            last_in = self._last_input_ns if self._last_input_ns is not None else \
                self.plan_start_ns
            if self._last_roll_ns is not None and t_ns - self._last_roll_ns > timeout:
                self.abort(t_ns, f'roll measurement lost: none for '
                           f'{(t_ns - self._last_roll_ns) / NS:.3f} s')
            elif self.moment.kind != 'held' and t_ns - last_in > timeout:
                self.abort(t_ns, f'moment measurement lost: none{self._moment_on} '
                           f'for {(t_ns - last_in) / NS:.3f} s')
            else:
                u = self._excitation(t_ns - self.plan_start_ns)
        if self.state == ABORTING:
            ramp = self.params.abort_ramp_s * NS
            since = t_ns - (self.abort_ns if self.abort_ns is not None else t_ns)
            frac = min(1.0, 1.0 - since / ramp) if ramp > 0 else 0.0
            if frac <= 0.0:
                self._stop(t_ns)
            else:
                u = self._abort_from * frac
        self._last_u = u
        if was_active or self.state in (RUNNING, ABORTING):
            # The record holds every command applied, and the zero that ends it.
            self.commands.add(t_ns, u)
            if self.moment.kind == 'held':
                self.moment.add(t_ns, u)
        self._collect()
        return u

    def _try_begin(self, t_ns: int) -> None:
        fresh = self._last_roll_ns is not None and \
            t_ns - self._last_roll_ns <= self.params.roll_timeout_s * NS
        heard = self._listeners is None or self._listeners >= self.params.min_subscribers
        if fresh and heard:
            self.plan_start_ns = t_ns
            self.state = RUNNING
            what = 'probe (ranging; the sweep is sized after it)' if \
                self.planner.stage == 'probe' else f'{self.plan.kind} excitation'
            self._emit('started', 'info',
                       f'{what}: {len(self.plan.segments)} segment(s), '
                       f'{self.plan.duration_ns / NS:.1f} s of rig time')
        elif t_ns - (self.start_ns if self.start_ns is not None else t_ns) > \
                self.params.start_timeout_s * NS:
            missing = [] if fresh else [f'no roll measurement{self._roll_on}']
            if not heard:
                missing.append(f'{self._listeners} of min_subscribers='
                               f'{self.params.min_subscribers} subscriber(s) of the moment')
            self.abort(t_ns, f'{" and ".join(missing)} within '
                       f'{self.params.start_timeout_s:g} s')

    def on_roll(self, t_ns: int, roll_rad: float) -> None:
        """A roll measurement (rad) stamped ``t_ns``; checks the safety limit."""
        if not math.isfinite(roll_rad):
            self._emit('warning', 'warn', f'non-finite roll {roll_rad} ignored')
            return
        self._last_roll_ns = int(t_ns) if self._last_roll_ns is None else \
            max(self._last_roll_ns, int(t_ns))
        if self.state in (RUNNING, ABORTING):
            self.roll.add(t_ns, roll_rad)
            self._peak_roll = max(self._peak_roll, abs(roll_rad))
        if self.state in (WAITING, RUNNING) and abs(roll_rad) > self._limit_rad:
            # The ramp runs on the command clock: it starts from the last command's time
            # (a measurement's stamp may run ahead of it).
            self.abort(self._now, f'roll {math.degrees(roll_rad):.2f} deg beyond the limit '
                       f'{self.params.roll_limit_deg:g} deg')
        self._collect()

    def on_input(self, t_ns: int, moment_nm: float) -> None:
        """A measured roll moment (N·m) stamped ``t_ns`` (input_source joint_state)."""
        if self.moment.kind != 'held' and math.isfinite(moment_nm) and \
                self.state in (RUNNING, ABORTING):
            self._last_input_ns = int(t_ns) if self._last_input_ns is None else \
                max(self._last_input_ns, int(t_ns))
            self.moment.add(t_ns, moment_nm)
            self._collect()

    def drain_events(self) -> list[FviEvent]:
        """Events since the last call, oldest first."""
        out, self._events = self._events, []
        return out

    # --- state -----------------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        """True once done or aborted (the moment is zero from then on)."""
        return self.state in (DONE, ABORTED)

    def progress(self) -> FviProgress:
        """Where the sweep is now."""
        segs = self.plan.segments
        i = self._segment
        seg = segs[i] if 0 <= i < len(segs) else None
        if self.plan_start_ns is None:
            left = self.plan.duration_ns / NS
        elif self.state in (RUNNING,):
            left = max(0.0, (self.plan.duration_ns - (self._now - self.plan_start_ns)) / NS)
        else:
            left = 0.0
        one = seg is not None and len(seg.lines_hz) == 1
        f = seg.lines_hz[0] if seg is not None and one else float('nan')
        amp = seg.amplitudes_nm[0] if seg is not None and one else self._seg_peak
        return FviProgress(self.state, i + 1, len(segs), f, amp, left, len(self.points),
                           self.reason, math.degrees(self._peak_roll),
                           stage_of(seg) if seg is not None else '')

    # --- internals -------------------------------------------------------------------------
    def _emit(self, kind: str, level: str, message: str) -> None:
        self._events.append(FviEvent(kind, self._now, level, message))

    def _stop(self, t_ns: int) -> None:
        self.state = ABORTED
        self._last_u = 0.0
        self._emit('stopped', 'error', f'excitation at zero after abort: {self.reason}')

    def _excitation(self, t_off: int) -> float:
        segs = self.plan.segments
        i = max(self._segment, 0)
        while i < len(segs) and t_off >= segs[i].end_ns:
            i += 1
        if i >= len(segs):
            return 0.0
        if i != self._segment and t_off >= segs[i].start_ns:
            self._segment = i
            seg = segs[i]
            self._peak_roll = 0.0
            if len(seg.lines_hz) > 1:
                self._seg_peak = seg.peak_nm() if self.params.ranging.enabled else \
                    self.params.amplitude_nm
            what = (f'{seg.lines_hz[0]:.4g} Hz, {seg.amplitudes_nm[0]:.3g} N*m'
                    if len(seg.lines_hz) == 1 else
                    f'{len(seg.lines_hz)} lines {seg.lines_hz[0]:.4g}-{seg.lines_hz[-1]:.4g} '
                    f'Hz, peak {self._seg_peak:.3g} N*m')
            stage = '' if seg.kind in ('sine', 'multisine') else f'{seg.kind}, '
            left = (self.plan.duration_ns - t_off) / NS
            self._emit('segment', 'info', f'step {i + 1}/{len(segs)}: {stage}{what}; '
                       f'{seg.periods} periods measured; {left:.0f} s of rig time left')
        return segs[i].moment(t_off)

    def _collect(self) -> None:
        """Estimate every segment whose window the records now cover; when all are, plan
        the next stage (module doc) or, with none, end once the plan's time is over."""
        if self.plan_start_ns is None or self.state not in (RUNNING,):
            return
        while self._estimate_covered() and not self.planner.finished:
            if not self._next_stage():
                break
        if self.state == RUNNING and self._pending >= len(self.plan.segments) and \
                self.planner.finished and \
                self._now - self.plan_start_ns >= self.plan.duration_ns:
            self.state = DONE
            self._emit('done', 'info', f'sweep done: {len(self.points)} point(s)')

    def _estimate_covered(self) -> bool:
        """Estimate the segments whose windows the records cover; True once all are."""
        assert self.plan_start_ns is not None
        segs = self.plan.segments
        while self._pending < len(segs):
            seg = segs[self._pending]
            w1 = self.plan_start_ns + seg.window_end_ns
            have_out = bool(self.roll.t_ns) and self.roll.t_ns[-1] >= w1
            have_in = bool(self.moment.t_ns) and self.moment.t_ns[-1] >= w1
            if not (have_out and have_in):
                return False
            try:
                points = estimate_segment(seg, self.plan_start_ns, self.moment, self.roll)
            except SampleError as exc:
                self._emit('warning', 'warn', f'segment {seg.index + 1} lost: {exc}')
                points = []
            self.points.extend(points)
            if points and points[0].samples < 0.9 * seg.samples:
                self._emit('warning', 'warn', f'segment {seg.index + 1}: '
                           f'{points[0].samples} of {seg.samples} roll samples')
            for p in points:
                self._emit('point', 'info',
                           f'{p.f_hz:.4g} Hz: |G| {p.magnitude:.4g}, phase '
                           f'{p.phase_deg:.1f} deg, coherence {p.coherence:.4f}, '
                           f'SNR {p.snr_db:.1f} dB')
            self._pending += 1
        return True

    def _next_stage(self) -> bool:
        """Ask the planner for the next stage; True when it added segments. A probe that
        sizes nothing aborts the sweep (with the ramp), saying why."""
        assert self.plan_start_ns is not None
        try:
            more, notes = self.planner.next(self.plan, self.points,
                                            self._now - self.plan_start_ns)
        except HisControlError as exc:
            self.abort(self._now, str(exc))
            return False
        for note in notes:
            self._emit(note.kind, note.level, note.message)
        if not more:
            return False
        self.plan = extended(self.plan, more)
        return True
