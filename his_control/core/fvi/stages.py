"""The sweep's stages, each decided once the points of the one before are in.

``probe`` (with ``ranging.enabled``: :mod:`.ranging`) -> ``sweep`` (the configured
excitation, sized from the probe with ranging) -> ``refine 1``, ``refine 2``... (with
``refine.enabled``: :mod:`.refine`) -> done. With both off there is one stage, the sweep as
configured. :class:`StagePlanner` is pure: :class:`~his_control.core.fvi.session.FviSession`
asks it for the next stage's segments when every segment so far has been estimated, and
appends them to its one plan (times from the same plan start), so the plan always holds
every segment that ran, the probe's included (kind ``probe``, never fitted).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from his_control.core.errors import ModelError
from his_control.core.fvi.excitation import (PROBE, REFINE, ExcitationPlan, Segment,
                                             build_plan, probe_plan, resettled, scaled,
                                             shifted, sine_segment, stepped_lines)
from his_control.core.fvi.params import FviParams
from his_control.core.fvi.phasors import FrfPoint
from his_control.core.fvi.quality import fit_candidates, fit_frf, noise_per_sample, passing
from his_control.core.fvi.ranging import (PlantEstimate, SizedLine, estimate_plant,
                                          ranged_multisine, ranged_stepped, settle_floor,
                                          size_line)
from his_control.core.fvi.refine import (candidate_lines, describe, pick_lines,
                                         predicted_point_std, within_tolerance)
from his_control.core.fvi.resonance import Resonance, resonance
from his_control.core.units import NS


#: A probe round is settled when it settled at least this fraction of what its own fit asks
#: (with 8 time constants asked: e^-6 of the transient left).
SETTLED = 0.75


@dataclass(frozen=True)
class StageNote:
    """What the planner tells the operator: event kind, level ('info', 'warn'), message."""

    kind: str
    level: str
    message: str


def _span(values: Sequence[float], fmt: str = '.3g') -> str:
    lo, hi = min(values), max(values)
    return f'{lo:{fmt}}' if f'{lo:{fmt}}' == f'{hi:{fmt}}' else f'{lo:{fmt}}-{hi:{fmt}}'


def _bounded(sized: Sequence[SizedLine]) -> str:
    counts: dict[str, int] = {}
    for s in sized:
        if s.limited_by:
            counts[s.limited_by] = counts.get(s.limited_by, 0) + 1
    return ', '.join(f'{n} set by {k}' for k, n in sorted(counts.items()))


class StagePlanner:
    """Decides each stage after the first (module doc).

    ``stage``: the stage planned last; ``finished``: no stage follows; ``estimate``: the
    probe's (ranging); ``resonance`` and ``converged``: the refinement's last judgement
    (``converged`` None when it did not judge); ``summary``: Markdown lines for the report.
    """

    def __init__(self, params: FviParams) -> None:
        self.params = params
        self.ranging = params.ranging.enabled
        self.stage = 'probe' if self.ranging else 'sweep'
        self.finished = False
        self.passes = 0
        self.estimate: PlantEstimate | None = None
        self.resonance: Resonance | None = None
        self.converged: bool | None = None
        self.summary: list[str] = []
        self.probe_round = 1
        self._round_first = 0                   # index of the probe round's first segment
        # The multisine's phases are designed now (at activation), not between two stages.
        self._template = build_plan(params) if self.ranging and \
            params.excitation == 'multisine' else None

    def first_plan(self) -> ExcitationPlan:
        """The first stage: the probe with ranging, else the sweep as configured."""
        return probe_plan(self.params) if self.ranging else build_plan(self.params)

    def next(self, plan: ExcitationPlan, points: Sequence[FrfPoint],
             now_rel_ns: int) -> tuple[tuple[Segment, ...], list[StageNote]]:
        """The next stage's segments (numbered on from ``plan``'s, from its end or from
        ``now_rel_ns``, ns from the plan start, whichever is later) and what to tell; no
        segments: the sweep is complete. ModelError when the probe sizes nothing (the sweep
        must stop)."""
        if self.finished:
            return (), []
        start = max(plan.duration_ns, int(now_rel_ns))
        if self.stage.startswith('probe'):
            return self._sweep(plan, points, start)
        return self._refine(plan, points, start)

    # --- ranging ---------------------------------------------------------------------------
    def _sweep(self, plan: ExcitationPlan, points: Sequence[FrfPoint],
               start: int) -> tuple[tuple[Segment, ...], list[StageNote]]:
        p = self.params
        # The last round's points only: another round measures the same lines again.
        probe = [pt for pt in points if pt.kind == PROBE and pt.segment >= self._round_first]
        try:
            est = estimate_plant(probe, p)
        except ModelError as exc:
            again = self._probe_again(plan, probe, start, str(exc))
            if again is not None:
                return again
            amp = plan.segments[-1].peak_nm()
            raise ModelError(f'ranging: the probe sizes nothing: {exc} (round '
                             f'{self.probe_round} of ranging.probe_rounds='
                             f'{p.ranging.probe_rounds}, {amp:.3g} N*m); raise '
                             'ranging.probe_amplitude_nm or check the rig') from None
        unsettled = self._settle_again(plan, est, start)
        if unsettled is not None:
            return unsettled
        self.estimate = est
        index = len(plan.segments)
        if self._template is not None:
            seg, sized, peak_roll = ranged_multisine(p, est, self._template.segments[0],
                                                     index, start)
            segs: tuple[Segment, ...] = (seg,)
            bound = f', set by {sized[0].limited_by}' if sized[0].limited_by else ''
            what = (f'multisine peak {sized[0].amplitude_nm:.3g} N*m{bound}, '
                    f'{seg.periods} period(s), predicted peak roll '
                    f'{math.degrees(peak_roll):.3g} deg')
        else:
            segs, sized = ranged_stepped(p, est, stepped_lines(p), index, start)
            bounded = _bounded(sized)
            what = (f'{len(segs)} line(s) at {_span([s.amplitude_nm for s in sized])} N*m'
                    f'{" (" + bounded + ")" if bounded else ""}, predicted roll '
                    f'{_span([math.degrees(s.roll_rad) for s in sized])} deg')
        snr = [s.snr_db for s in sized]
        rig_s = (segs[-1].end_ns - segs[0].start_ns) / NS
        settle = settle_floor(p, est)
        res = resonance(est.fit)
        found = f'; its resonance {describe(res)}' if res is not None else ''
        msg = (f'ranging: the probe ({len(probe)} point(s)) gives the roll noise '
               f'{math.degrees(est.noise_rad):.3g} deg per sample{found}; sweep: {what}, '
               f'SNR {min(snr):.0f} dB or more predicted, settle {settle:.1f} s or more, '
               f'{rig_s:.0f} s of rig time')
        notes = [StageNote('ranged', 'info', msg)]
        self.summary.append(f'Amplitude ranging: {msg[len("ranging: "):]}.')
        short = [s for s in sized if s.snr_db < p.ranging.min_snr_db]
        if short:
            warn = (f'ranging: {len(short)} line(s) short of ranging.min_snr_db='
                    f'{p.ranging.min_snr_db:g} dB at their largest moment and longest '
                    'window: ' + ', '.join(f'{s.f_hz:.4g} Hz ({s.snr_db:.0f} dB)'
                                           for s in short[:5]))
            notes.append(StageNote('warning', 'warn', warn))
            self.summary.append(warn[0].upper() + warn[1:] + '.')
        self.stage = 'sweep'
        return segs, notes

    def _settle_again(self, plan: ExcitationPlan, est: PlantEstimate,
                      start: int) -> tuple[tuple[Segment, ...], list[StageNote]] | None:
        """The last probe round again, settled as its own fit asks, when it settled less than
        :data:`SETTLED` of that (and a round is left); else None.

        A probe that did not settle (a lightly damped rig: 8 s where 1 / (zeta w_n) is 10 s)
        measures the transient too, which makes the rig look more damped than it is, so the
        settle it asks for is too short again: each round settles as the last asked, until
        one settled as much as its own fit asks (a fixed point)."""
        r = self.params.ranging
        need = settle_floor(self.params, est)
        last = plan.segments[self._round_first:]
        used = min((s.window_start_ns - s.start_ns - s.ramp_ns) / NS for s in last)
        if used >= SETTLED * need or self.probe_round >= r.probe_rounds:
            return None
        index = len(plan.segments)
        segs: list[Segment] = []
        cursor = start
        for i, seg in enumerate(last):
            seg = resettled(self.params, shifted(seg, index + i, cursor - seg.start_ns), need)
            segs.append(seg)
            cursor = seg.end_ns
        self.probe_round += 1
        self._round_first = index
        self.stage = f'probe {self.probe_round}'
        res = resonance(est.fit)
        found = f' (zeta {res.zeta:.3g})' if res is not None else ''
        msg = (f'ranging: the probe settled {used:.1f} s, its fit{found} asks {need:.1f} s '
               f'({r.settle_time_constants:g} time constants): probing again, settled so '
               f'(round {self.probe_round} of {r.probe_rounds})')
        self.summary.append(msg[0].upper() + msg[1:] + '.')
        return tuple(segs), [StageNote('probe', 'info', msg)]

    def _probe_again(self, plan: ExcitationPlan, probe: Sequence[FrfPoint], start: int,
                     why: str) -> tuple[tuple[Segment, ...], list[StageNote]] | None:
        """The last probe round again at a larger moment, or None when no round is left or
        there is no room: ``k = min(10, target_roll / largest roll)``, the largest roll that
        of the round's line (a multisine: the sum of its lines, a bound of its peak), at
        most ``max_amplitude_nm``; less than 1.5 times the last is not worth a round."""
        r = self.params.ranging
        if self.probe_round >= r.probe_rounds:
            return None
        last = plan.segments[self._round_first:]
        rolls: dict[int, float] = {}
        for pt in probe:
            rolls[pt.segment] = rolls.get(pt.segment, 0.0) + pt.output_amplitude
        largest = max(rolls.values(), default=0.0)
        k = 10.0 if largest <= 0.0 else min(10.0, math.radians(r.target_roll_deg) / largest)
        peak = max(s.peak_nm() for s in last)
        k = min(k, r.max_amplitude_nm / max(s.peak_bound_nm() for s in last))
        if k < 1.5:
            return None
        index = len(plan.segments)
        offset = start - last[0].start_ns
        segs = tuple(shifted(scaled(s, k), index + i, offset) for i, s in enumerate(last))
        self.probe_round += 1
        self._round_first = index
        self.stage = f'probe {self.probe_round}'
        msg = (f'ranging: the probe at {peak:.3g} N*m sizes nothing ({why}); its largest '
               f'roll {math.degrees(largest):.3g} deg: probing again at {k * peak:.3g} N*m '
               f'(round {self.probe_round} of {r.probe_rounds})')
        self.summary.append(msg[0].upper() + msg[1:] + '.')
        return segs, [StageNote('probe', 'warn', msg)]

    # --- refinement ------------------------------------------------------------------------
    def _stop(self, level: str, message: str) -> tuple[tuple[Segment, ...], list[StageNote]]:
        self.finished = True
        self.summary.append(message[0].upper() + message[1:] + '.')
        return (), [StageNote('refined', level, message)]

    def _refine(self, plan: ExcitationPlan, points: Sequence[FrfPoint],
                start: int) -> tuple[tuple[Segment, ...], list[StageNote]]:
        p = self.params
        rp = p.refine
        if not rp.enabled:
            self.finished = True
            return (), []
        after = 'the sweep' if self.passes == 0 else f'{self.passes} extra pass(es)'
        fitted = fit_candidates(points)
        good = passing(fitted, p.fit)
        over = p.fit.overparameterised(len(good))
        try:
            if over:
                raise ModelError(over)
            fit = fit_frf(good, p.fit)
        except ModelError as exc:
            return self._stop('warn', f'refinement stopped after {after}: no fit ({exc})')
        res = resonance(fit)
        if res is None or not fit.tf.is_stable():
            return self._stop('warn', f'refinement stopped after {after}: the fit has no '
                              'stable resonance to refine')
        self.resonance = res
        tol = (f'tolerance {rp.wn_tolerance_pct:g} % on f_n, {rp.damping_tolerance_pct:g} % '
               'on zeta')
        if within_tolerance(res, rp):
            self.converged = True
            return self._stop('info', f'resonance known within {tol} after {after}: '
                              f'{describe(res)}')
        if self.passes >= rp.max_passes:
            self.converged = False
            return self._stop('warn', f'resonance NOT known within {tol} after '
                              f'refine.max_passes={rp.max_passes} extra pass(es): '
                              f'{describe(res)}')
        noise = self.estimate.noise_rad if self.estimate is not None else \
            noise_per_sample(good)
        est = PlantEstimate(fit, noise if math.isfinite(noise) else 0.0)
        taken = [pt.f_hz for pt in fitted]
        sized = [size_line(p, est, f, ranged=self.ranging)
                 for f, _, _ in candidate_lines(p, res, taken)]
        sized = [s for s in sized if not any(abs(s.f_hz - t) <= 1e-9 * t for t in taken)]
        if not sized:
            self.converged = False
            return self._stop('warn', f'refinement stopped after {after}: no line left to '
                              f'add around {res.f_hz:.4g} Hz; {describe(res)}')
        picked = pick_lines(fit, [s.f_hz for s in sized],
                            [predicted_point_std(s.amplitude_nm, est.noise_rad, s.samples)
                             for s in sized], rp.lines_per_pass, rp)
        chosen = sorted((sized[k] for k in picked), key=lambda s: s.f_hz)
        settle = settle_floor(p, est) if self.ranging else None
        segs: list[Segment] = []
        cursor = start
        for s in chosen:
            seg = sine_segment(p, len(plan.segments) + len(segs), REFINE, s.f_hz, s.periods,
                               s.samples, s.amplitude_nm, cursor, settle)
            segs.append(seg)
            cursor = seg.end_ns
        self.passes += 1
        self.stage = f'refine {self.passes}'
        rig_s = (cursor - start) / NS
        msg = (f'refinement pass {self.passes}: after {after} {describe(res)}, not within '
               f'{tol}: {len(segs)} line(s) at '
               + ', '.join(f'{s.f_hz:.4g}' for s in chosen) +
               f' Hz, {_span([s.amplitude_nm for s in chosen])} N*m, {rig_s:.0f} s of rig '
               'time')
        self.summary.append(msg[0].upper() + msg[1:] + '.')
        return tuple(segs), [StageNote('refine', 'info', msg)]


def stage_of(seg: Segment) -> str:
    """The stage a segment belongs to by its kind: probe, sweep or refine."""
    return {PROBE: 'probe', REFINE: 'refine'}.get(seg.kind, 'sweep')


def amplitudes_by_stage(plan: ExcitationPlan) -> dict[str, list[float]]:
    """Each stage's moments (N·m: a sine's amplitude, a multisine's peak), in plan order."""
    out: dict[str, list[float]] = {}
    for seg in plan.segments:
        a = seg.amplitudes_nm[0] if len(seg.lines_hz) == 1 else seg.peak_nm()
        out.setdefault(stage_of(seg), []).append(float(np.round(a, 12)))
    return out
