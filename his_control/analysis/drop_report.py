"""``his_drop_report``: drop-test metrics and plots from recorded bags, offline, without ROS.

For each bag: find the drop (in ``sim/truth``: its ``drop`` flag, else the step of the roll
actuator's moment, else the jump of roll; without ground truth: the first sudden change of
the measured roll, from ``roll/measured`` or the two LVDT displacements; for a release, the
instant the held angle is let go), then compute over the rest of the record (or ``--window``
seconds of it):

- peak roll (deg), its time, the final roll and the 2 % settling time
  (:func:`his_control.core.metrics.response_metrics`, as ``his_experiment`` does: step drops
  settle into 2 % of the final value, releases into 2 % of the release angle);
- actuator travel (largest piston excursion from its position at the drop, mm) and the largest
  motor speed (rad/s), from ``actuator/state`` (or the truth);
- the peak circuit pressure (largest of P1, P2, kPa) and the largest pressure difference.

Each run is compared with the paper's figures for its controller (passive, moderate or
aggressive: ``lqr_controller``'s ``mode`` and ``design.preset`` in the bag's recorded context,
changed by its recorded ``/parameter_events``, at the end of the analysed record; the record
column says so when it changed after the drop); "—" where the bag does not say which
controller ran. The plot shows, on axes sharing the time
axis, the roll (true or measured) with the recorded estimate (deg), the motor speed with its
command (rad/s), the piston travel (mm) and the circuit pressures (kPa); a stretch with no
samples (a lost chunk, a NaN) is drawn as a gap.

The table's last column says whether a record is complete: one that ends before the peak, or
less than :data:`CONFIRM_S` after the roll entered the band, has those figures "not measured";
a damaged bag (lost chunks, gaps after the drop) is marked. Bags of the same folder name are
told apart by their parent folders (``a/run``, ``b/run``).

Writes one PNG per bag and ``drop_report.md`` (the table, also printed) into a new folder
(``--out``; default ``./drop_report`` or the first free ``drop_report_N``). With
``--replay-chain`` it also replays each bag's LVDT voltages and actuator states through the
nodes' chain offline (:func:`his_control.analysis.chain_replay.replay_chain`) and prints, per
bag, how far the offline roll estimate (rad) and command (rad/s) are from the recorded ones. A
damaged bag gives one line per damaged place on stderr and the report of what could be read;
the exit code is 2 when a bag gave nothing to report (or on a bad argument), else 0.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from his_control import __version__
from his_control.analysis.chain_replay import TOPICS as REPLAY_TOPICS
from his_control.analysis.chain_replay import replay_chain
from his_control.analysis.output_dir import make_output_dir, plan_output_dir
from his_control.core.errors import HisControlError
from his_control.core.lvdt.geometry import roll_from_displacements
from his_control.core import paper
from his_control.core.metrics import ResponseMetrics, response_metrics
from his_control.recording.bag_reader import (Bag, BagDecodeError, BagReadError, joint_field,
                                              parameters_at, read_bag)
from his_control.analysis.plotting import pyplot
from his_control.core.units import NS, stamp_ns

FloatArray = NDArray[np.float64]
#: What the table shows for a figure the paper has none of, or for a controller not known.
UNKNOWN = '\u2014'
#: The controllers the paper has drop-test figures for (section 5).
PAPER_CONTROLLERS = ('passive', 'moderate', 'aggressive')
TOPICS = ('sim/truth', 'actuator/state', 'his/pressure/p1', 'his/pressure/p2', 'roll/measured',
          'lvdt/left/displacement', 'lvdt/right/displacement', 'roll/estimate',
          'actuator/speed_cmd', 'parameter_events')


def controller_of(bag: Bag, t_ns: int | None = None) -> str | None:
    """The controller in force at log time ``t_ns`` (None: at the end of the bag), from
    ``lqr_controller``'s parameters in the bag's context and its recorded
    ``/parameter_events`` (:func:`his_control.recording.bag_reader.parameters_at`):
    'passive' (``mode: passive``), the preset of an active one ('moderate', 'aggressive',
    'custom', ...); None when the bag holds no such parameters."""
    params = parameters_at(bag, '/lqr_controller', t_ns)
    if not params:
        return None
    mode = params.get('mode')
    if mode == 'passive':
        return 'passive'
    preset = params.get('design.preset')
    if mode == 'active' and isinstance(preset, str) and preset:
        return preset
    return None


def paper_figures(mode: str, controller: str | None) -> tuple[str, str]:
    """The paper's drop-test peak (deg) and settling time (s) for a run of ``mode`` ('step'
    or 'release') with ``controller``, as printed; :data:`UNKNOWN` where it has none."""
    if controller not in PAPER_CONTROLLERS:
        return UNKNOWN, UNKNOWN
    settle = paper.SETTLING_S['passive' if controller == 'passive' else 'active']
    peak = str(paper.DROP_PEAK_DEG[controller]) if mode == 'step' else '(start angle)'
    return peak, f'{settle:g}'


class DropReportError(HisControlError):
    """A bag holds nothing a drop test can be computed from; the message says why."""


@dataclass
class Series:
    """A sampled signal: times (ns) and values, sorted by time."""

    t_ns: NDArray[np.int64]
    y: FloatArray

    @staticmethod
    def of(pairs: Sequence[tuple[int, float]]) -> Series:
        """From (t_ns, value) pairs, sorted."""
        pairs = sorted(pairs)
        return Series(np.array([p[0] for p in pairs], dtype=np.int64),
                      np.array([p[1] for p in pairs], dtype=float))

    def after(self, t0_ns: int, t1_ns: int | None = None) -> Series:
        """Samples with ``t0 < t`` (and ``t <= t1``)."""
        keep = self.t_ns > t0_ns
        if t1_ns is not None:
            keep &= self.t_ns <= t1_ns
        return Series(self.t_ns[keep], self.y[keep])


@dataclass
class DropResult:
    """One bag's drop test: the roll trace from the drop and the figures."""

    bag: Path
    mode: str
    source: str
    drop_ns: int
    t_s: FloatArray
    roll_deg: FloatArray
    metrics: ResponseMetrics
    travel_mm: float | None = None
    speed_rad_s: float | None = None
    peak_pressure_kpa: float | None = None
    peak_dp_kpa: float | None = None
    description: str = ''
    damage: list[str] = field(default_factory=list)
    extra: dict[str, Series] = field(default_factory=dict)
    #: Stretches with no roll sample after the drop: (start s after the drop, length s).
    gaps: list[tuple[float, float]] = field(default_factory=list)
    #: Why the peak and/or the settling time are not measured ('' when they are).
    incomplete: str = ''
    peak_measured: bool = True
    settling_measured: bool = True
    #: The name in the table and of the PNG ('' : the bag's folder or file name).
    name: str = ''
    #: The controller that ran (:func:`controller_of` at the end of the analysed record),
    #: None when the bag does not say.
    controller: str | None = None
    #: How the controller changed between the drop and the end of the record ('': it did not).
    controller_change: str = ''

    @property
    def label(self) -> str:
        """The name in the table: the bag's folder (or file) name unless given another."""
        return self.name or self.bag.name or str(self.bag)

    @property
    def marks(self) -> list[str]:
        """What makes this record incomplete or damaged, for the table (empty: complete)."""
        out = [self.incomplete] if self.incomplete else []
        if self.controller_change:
            out.append(self.controller_change)
        if self.damage or self.gaps:
            what = []
            if self.damage:
                what.append(f'{len(self.damage)} damaged place(s) in the bag')
            if self.gaps:
                lost = sum(g[1] for g in self.gaps)
                start, length = max(self.gaps, key=lambda g: g[1])
                what.append(f'{len(self.gaps)} gap(s) after the drop, {lost:.2f} s of roll '
                            f'missing (largest {length:.2f} s at {start:.2f} s)')
            out.append('damaged: ' + '; '.join(what))
            m = self.metrics
            if m.settling_time_s is not None and any(
                    abs(g[0] + g[1] - m.settling_time_s) < 1e-9 for g in self.gaps):
                out.append('settling time follows a gap: it may be earlier')
        return out


def _stamp_ns(msg: Any, fallback: int) -> int:
    stamp = msg.header.stamp
    t = stamp_ns(stamp)
    return t if t > 0 else fallback


def _log_of_stamp(rows: list[tuple[int, Any]], t_ns: int) -> int:
    """The log time of the first of ``rows`` (log time, message) stamped after ``t_ns``;
    ``t_ns`` itself when there is none."""
    for log_ns, msg in rows:
        if _stamp_ns(msg, log_ns) > t_ns:
            return log_ns
    return t_ns


def _decoded(bag: Bag, topic: str, notes: list[str]) -> list[tuple[int, Any]]:
    name = bag.topic_name(topic)
    if name is None:
        return []
    out = []
    failed = 0
    for m in bag.on(name):
        try:
            out.append((m.log_time_ns, bag.decode(m)))
        except BagDecodeError as exc:
            failed += 1
            if failed == 1:
                notes.append(str(exc))
    return out


def _joint_series(msgs: list[tuple[int, Any]], joint: str, field_name: str) -> Series | None:
    pairs = []
    for log_ns, msg in msgs:
        v = joint_field(msg, joint, field_name)
        if v is not None and math.isfinite(v):
            pairs.append((_stamp_ns(msg, log_ns), v))
    return Series.of(pairs) if pairs else None


def first_sudden_change(y: FloatArray, k: float = 8.0) -> int | None:
    """Index of the first sample after a sudden change of ``y``, None if there is none.

    "Sudden": a sample-to-sample change larger than ``k`` robust standard deviations of the
    changes (median absolute deviation, so the response itself barely moves the estimate).
    The index is walked back to where ``y`` starts leaving its level before the change.
    """
    y = np.asarray(y, dtype=float)
    if y.size < 4:
        return None
    dy = np.diff(y)
    spread = 1.4826 * float(np.median(np.abs(dy - np.median(dy))))
    threshold = max(k * spread, 1e-12 * max(1.0, float(np.max(np.abs(y)))))
    big = np.flatnonzero(np.abs(dy) > threshold)
    if big.size == 0:
        return None
    i = int(big[0]) + 1
    level = float(np.median(y[:i]))
    noise = max(spread / math.sqrt(2.0), 1e-15)
    while i > 1 and abs(y[i - 1] - level) > 3.0 * noise:
        i -= 1
    return i


def release_instant(y: FloatArray, jump: int, k: float = 8.0) -> int:
    """Index of the first sample after a held level that starts at ``jump`` is let go.

    A release lifts the frame to its angle (the jump), holds it (a plateau, maybe of no
    length) and lets go: the first sample leaving the plateau by more than ``k`` noise
    standard deviations, walked back to where it starts leaving.
    """
    y = np.asarray(y, dtype=float)
    dy = np.diff(y)
    spread = 1.4826 * float(np.median(np.abs(dy - np.median(dy))))
    noise = max(spread / math.sqrt(2.0), 1e-12 * max(1.0, float(np.max(np.abs(y)))))
    level = float(np.median(y[jump:jump + 3]))
    away = np.flatnonzero(np.abs(y[jump:] - level) > k * noise)
    if away.size == 0:
        return jump
    i = jump + int(away[0])
    while i > jump + 1 and abs(y[i - 1] - level) > 2.0 * noise:
        i -= 1
    return i


def _truth_drop(truth: list[tuple[int, Any]]) -> tuple[Series, str, int] | None:
    roll = _joint_series(truth, 'roll', 'position')
    if roll is None or roll.y.size < 4:
        return None
    dist = _joint_series(truth, 'roll_actuator', 'effort')
    stepped = dist is not None and dist.y.size == roll.y.size and bool(np.any(
        np.abs(dist.y - dist.y[0]) > 1e-9 * max(1.0, float(np.max(np.abs(dist.y))))))
    flag = _joint_series(truth, 'drop', 'position')
    if flag is not None and flag.y.size == roll.y.size:
        # sim_rig marks the drop instant: the step applied, or the crane letting go.
        on = np.flatnonzero(flag.y > 0.5)
        if on.size and on[0] > 0:
            return roll, 'step' if stepped else 'release', int(roll.t_ns[on[0] - 1])
    if stepped and dist is not None:
        moved = np.flatnonzero(np.abs(dist.y - dist.y[0]) > 1e-9 * max(1.0, abs(dist.y).max()))
        if moved[0] > 0:
            return roll, 'step', int(roll.t_ns[moved[0] - 1])
    i = first_sudden_change(roll.y)
    if i is None or i == 0:
        return None
    i = release_instant(roll.y, i)
    return roll, 'release', int(roll.t_ns[i - 1])


def _measured_roll(bag: Bag, notes: list[str]) -> tuple[Series, str] | None:
    measured = _decoded(bag, 'roll/measured', notes)
    if measured:
        return Series.of([(_stamp_ns(m, t), float(m.vector.x)) for t, m in measured]), \
            'roll/measured'
    left = _decoded(bag, 'lvdt/left/displacement', notes)
    right = _decoded(bag, 'lvdt/right/displacement', notes)
    if not (left and right):
        return None
    arm = None
    for params in bag.context.node_parameters.values():
        for key, value in params.items():
            if key.endswith('lever_arm_m') and isinstance(value, (int, float)):
                arm = float(value)
    if arm is None:
        arm = 0.5
        notes.append('lever arm not in the bag: 0.5 m assumed')
    rs = Series.of([(_stamp_ns(m, t), float(m.point.z)) for t, m in right])
    pairs = []
    for t, m in left:
        tl = _stamp_ns(m, t)
        j = int(np.searchsorted(rs.t_ns, tl))
        if j < rs.t_ns.size and rs.t_ns[j] == tl:
            try:
                pairs.append((tl, roll_from_displacements(float(m.point.z), rs.y[j], arm)))
            except HisControlError:
                continue
    return (Series.of(pairs), 'lvdt displacements') if pairs else None


def _rest_level(before: FloatArray, mode: str) -> float | None:
    """Roll at rest before the step, or before the crane lifted the frame; None if unseen."""
    if before.size == 0:
        return None
    if mode == 'step':
        return float(np.mean(before[-20:]))
    lift = first_sudden_change(before)
    if lift is None:
        return None
    return float(np.mean(before[max(0, lift - 20):lift]))


def analyse(bag: Bag, window_s: float | None = None) -> DropResult:
    """The drop test in ``bag``; DropReportError when there is none to be found."""
    notes = [str(d) for d in bag.damage]
    truth = _decoded(bag, 'sim/truth', notes)
    found = _truth_drop(truth) if truth else None
    source = 'sim/truth'
    if found is None:
        measured = _measured_roll(bag, notes)
        if measured is None:
            undecodable = notes[len(bag.damage):]   # why a topic that is there gave nothing
            why = f' ({"; ".join(undecodable)})' if undecodable else ''
            raise DropReportError(f'{bag.path}: no sim/truth, roll/measured or LVDT '
                                  f'displacements with a drop in them{why}')
        roll, source = measured
        i = first_sudden_change(roll.y)
        if i is None or i == 0:
            raise DropReportError(f'{bag.path}: no sudden change of roll ({source}): '
                                  'no drop recorded')
        # Step or release: a release jumps to its angle (held, then let go), a step leaves
        # its level smoothly.
        jump = abs(roll.y[i] - roll.y[i - 1])
        if jump > 0.5 * float(np.max(np.abs(roll.y[i:] - roll.y[i - 1]))):
            i = release_instant(roll.y, i)
            found = (roll, 'release', int(roll.t_ns[i - 1]))
        else:
            found = (roll, 'step', int(roll.t_ns[i - 1]))
    roll, mode, t0 = found
    level = _rest_level(roll.y[roll.t_ns <= t0], mode)
    t1 = None if window_s is None else t0 + int(window_s * NS)
    post = roll.after(t0, t1)
    if post.y.size < 2:
        raise DropReportError(f'{bag.path}: the record ends at the drop')
    t_s = (post.t_ns - t0) / NS
    roll_deg = np.degrees(post.y)
    level_deg = None if level is None else math.degrees(level)
    # A step starts from the rest level, a release returns to it (as his_experiment does).
    metrics = response_metrics(t_s, roll_deg, initial=level_deg if mode == 'step' else None,
                               final=level_deg if mode == 'release' else None)
    # The parameter events are ordered by log time (the recorder's clock at receipt), the
    # drop by the samples' stamps: the controller at the drop is the one in force when the
    # first sample after the drop was logged.
    rows = truth if source == 'sim/truth' else _decoded(
        bag, 'roll/measured' if source == 'roll/measured' else 'lvdt/left/displacement', [])
    at_drop = controller_of(bag, _log_of_stamp(rows, t0))
    at_end = controller_of(bag, None if t1 is None else _log_of_stamp(rows, t1))
    result = DropResult(bag.path, mode, source, t0, t_s, roll_deg, metrics,
                        description=bag.context.description, damage=notes,
                        controller=at_end)
    if at_drop != at_end:
        result.controller_change = (f'controller {at_drop or "unknown"} at the drop, '
                                    f'{at_end or "unknown"} at the end')
    _completeness(result)
    _actuator_and_pressure(bag, truth, result, t0, t1, notes)
    _estimate_and_command(bag, result, t0, t1, notes)
    return result


#: The settling time counts only when the record goes on this long within the band after it.
CONFIRM_S = 1.0
#: A stretch without roll samples longer than this many median sample intervals is a gap.
GAP_FACTOR = 10.0


def _completeness(r: DropResult) -> None:
    """Mark what the record cannot tell: a peak it ends before, a settling it does not show
    held for :data:`CONFIRM_S`, gaps (lost chunks) after the drop."""
    t, y, m = r.t_s, r.roll_deg, r.metrics
    dt = np.diff(t)
    if dt.size:
        nominal = float(np.median(dt))
        big = np.flatnonzero(dt > max(GAP_FACTOR * nominal, 1e-3))
        r.gaps = [(float(t[i]), float(dt[i])) for i in big]
    end = float(t[-1])
    k = int(np.argmax(np.abs(y)))
    # Past the peak: the roll came back from it by more than the settling band.
    passed = bool(np.any(np.abs(y[k:]) < abs(y[k]) - m.band)) if m.band > 0 else False
    confirmed = m.settling_time_s is not None and end - m.settling_time_s >= CONFIRM_S
    r.peak_measured = passed or confirmed
    r.settling_measured = confirmed
    if not r.peak_measured:
        r.incomplete = (f'record ends {end:.2f} s after the drop: peak and settling not '
                        'measured')
    elif m.settling_time_s is None:
        r.incomplete = f'record ends {end:.2f} s after the drop, before the roll settled'
        r.settling_measured = True    # "not settled" within the record is a measurement
    elif not confirmed:
        r.incomplete = (f'record ends {end - m.settling_time_s:.2f} s after the roll entered '
                        f'the band: settling not measured (needs {CONFIRM_S:g} s)')


def _actuator_and_pressure(bag: Bag, truth: list[tuple[int, Any]], result: DropResult,
                           t0: int, t1: int | None, notes: list[str]) -> None:
    state = _decoded(bag, 'actuator/state', notes) or truth
    piston = _joint_series(state, 'his_piston', 'position')
    speed = _joint_series(state, 'his_motor', 'velocity')
    if piston is not None and piston.y.size:
        start = piston.y[piston.t_ns <= t0]
        x0 = float(start[-1]) if start.size else float(piston.y[0])
        post = piston.after(t0, t1)
        if post.y.size:
            result.travel_mm = 1e3 * float(np.max(np.abs(post.y - x0)))
            result.extra['piston_mm'] = Series(post.t_ns, 1e3 * (post.y - x0))
    if speed is not None:
        post = speed.after(t0, t1)
        if post.y.size:
            result.speed_rad_s = float(np.max(np.abs(post.y)))
            result.extra['motor_rad_s'] = post
    peaks = []
    for name in ('p1', 'p2'):
        msgs = _decoded(bag, f'his/pressure/{name}', notes)
        if msgs:
            # A sample that is not finite stays NaN: a gap in the plot, never a value.
            s = Series.of([(_stamp_ns(m, t), float(m.fluid_pressure)) for t, m in msgs])
            post = s.after(t0, t1)
            if post.y.size:
                result.extra[name] = Series(post.t_ns, post.y / 1e3)
                if np.any(np.isfinite(post.y)):
                    peaks.append(float(np.nanmax(post.y)))
    if peaks:
        result.peak_pressure_kpa = max(peaks) / 1e3
    p1, p2 = (_finite(result.extra.get(k)) for k in ('p1', 'p2'))
    if p1 is not None and p2 is not None:
        # The two topics need not hold the same samples (one may be lost): P2 at P1's stamps.
        p2_at_p1 = np.interp(p1.t_ns, p2.t_ns, p2.y)
        result.peak_dp_kpa = float(np.max(np.abs(p1.y - p2_at_p1)))


def _finite(s: Series | None) -> Series | None:
    """The finite samples of ``s``; None when there are none."""
    if s is None:
        return None
    keep = np.isfinite(s.y)
    return Series(s.t_ns[keep], s.y[keep]) if np.any(keep) else None


def _estimate_and_command(bag: Bag, result: DropResult, t0: int, t1: int | None,
                          notes: list[str]) -> None:
    """The recorded roll estimate (deg; NaN where not valid) and motor speed command
    (rad/s) from the drop on, into ``result.extra`` ('estimate_deg', 'command_rad_s')."""
    pairs = []
    for log_ns, msg in _decoded(bag, 'roll/estimate', notes):
        roll = joint_field(msg, 'roll', 'position')
        if roll is None:
            continue
        valid = joint_field(msg, 'estimate_valid', 'position')
        ok = (valid is None or valid > 0.5) and math.isfinite(roll)
        pairs.append((_stamp_ns(msg, log_ns), math.degrees(roll) if ok else math.nan))
    if pairs:
        post = Series.of(pairs).after(t0, t1)
        if post.y.size:
            result.extra['estimate_deg'] = post
    command = _joint_series(_decoded(bag, 'actuator/speed_cmd', notes), 'his_motor',
                            'velocity')
    if command is not None:
        post = command.after(t0, t1)
        if post.y.size:
            result.extra['command_rad_s'] = post


def with_gaps(t: FloatArray, y: FloatArray, factor: float = GAP_FACTOR
              ) -> tuple[FloatArray, FloatArray]:
    """``t``, ``y`` with a NaN sample in each stretch without samples longer than ``factor``
    median intervals (at least 1 ms), so a line drawn through them breaks there instead of
    bridging what was not recorded. NaN values are kept as they are."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.size < 3:
        return t, y
    dt = np.diff(t)
    big = np.flatnonzero(dt > max(factor * float(np.median(dt)), 1e-3))
    if big.size == 0:
        return t, y
    return (np.insert(t, big + 1, t[big] + 0.5 * dt[big]),
            np.insert(y, big + 1, math.nan))


#: The plot's axes, top to bottom: (y label, [(extra key, line label, style)]).
PLOT_AXES = (
    ('roll (deg)', [('estimate_deg', 'roll estimate (roll/estimate)', '--')]),
    ('motor speed (rad/s)', [('motor_rad_s', 'motor speed', '-'),
                             ('command_rad_s', 'speed command (actuator/speed_cmd)', '--')]),
    ('piston travel (mm)', [('piston_mm', 'piston from its position at the drop', '-')]),
    ('pressure (kPa)', [('p1', 'P1', '-'), ('p2', 'P2', '-')]),
)


def figure(result: DropResult) -> Any:
    """The report's figure of one bag (a matplotlib Figure; the caller closes it): on axes
    sharing the time from the drop, the roll and its estimate (deg) with the settling band,
    the motor speed and its command (rad/s), the piston travel (mm), the pressures (kPa).
    Lines break where samples are missing (:func:`with_gaps`)."""
    plt = pyplot()
    m = result.metrics
    fig, axes = plt.subplots(len(PLOT_AXES), 1, figsize=(8, 10), sharex=True)
    ax = axes[0]
    ax.plot(*with_gaps(result.t_s, result.roll_deg), lw=1.0, label=f'roll ({result.source})')
    ax.axhspan(m.final - m.band, m.final + m.band, color='tab:green', alpha=0.2,
               label=f'{100 * m.band_fraction:.0f} % band')
    ax.plot([m.peak_time_s + result.t_s[0]], [result.roll_deg[np.argmax(np.abs(
        result.roll_deg))]], 'rv', label=f'peak {m.peak:.2f} deg')
    if m.settling_time_s is not None:
        ax.axvline(m.settling_time_s + result.t_s[0], color='tab:green', ls='--',
                   label=f'settled {m.settling_time_s:.2f} s')
    for ax, (ylabel, lines) in zip(axes, PLOT_AXES):
        for key, label, style in lines:
            s = result.extra.get(key)
            if s is not None:
                ax.plot(*with_gaps((s.t_ns - result.drop_ns) / NS, s.y), ls=style, lw=1.0,
                        label=label)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        if ax.lines:
            ax.legend(loc='upper right', fontsize=8)
    axes[-1].set_xlabel('time from the drop (s)')
    controller = result.controller or 'controller not recorded'
    fig.suptitle(f'{result.label}: {result.mode} drop, {controller}')
    fig.tight_layout()
    return fig


def plot(result: DropResult, path: Path) -> Path:
    """One PNG of :func:`figure`."""
    plt = pyplot()
    fig = figure(result)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=100)
    finally:
        plt.close(fig)
    return path


def _fmt(value: float | None, digits: int = 2) -> str:
    return '-' if value is None else f'{value:.{digits}f}'


def table(results: Sequence[DropResult]) -> str:
    """The comparison table (Markdown)."""
    lines = [f'# Drop tests from bags (his_control {__version__})', '',
             '| bag | mode | controller | source | peak roll (deg) | paper | 2 % settling (s) '
             '| paper | final (deg) | travel (mm) | motor speed (rad/s) | peak pressure (kPa) '
             '| peak P1-P2 (kPa) | record |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for r in results:
        m = r.metrics
        settle = _fmt(m.settling_time_s) if m.settling_time_s is not None else 'not settled'
        peak = f'{m.peak:.3f}' if r.peak_measured else 'not measured'
        final = f'{m.final:.3f}' if r.peak_measured else 'not measured'
        if not r.settling_measured:
            settle = 'not measured'
        paper_peak, paper_settle = paper_figures(r.mode, r.controller)
        record = '; '.join(r.marks).replace('|', '/') or 'complete'
        controller = (r.controller or UNKNOWN).replace('|', '/')
        lines.append(f'| {r.label} | {r.mode} | {controller} | {r.source} | {peak} | '
                     f'{paper_peak} | '
                     f'{settle} | {paper_settle} | {final} | {_fmt(r.travel_mm)} | '
                     f'{_fmt(r.speed_rad_s)} | {_fmt(r.peak_pressure_kpa, 1)} | '
                     f'{_fmt(r.peak_dp_kpa, 1)} | {record} |')
    lines += ['', 'Settling band: 2 % of the change from the initial to the final roll '
              '(step: of the final value; release: of the release angle). Controller: '
              'lqr_controller\'s mode and design.preset in the bag\'s recorded context '
              f'({UNKNOWN}: not recorded). Paper figures: section 5, for the run\'s '
              f'controller ({UNKNOWN}: a controller the paper has no figure for, or not '
              'known). Record: complete, or why a figure is not '
              f'measured (the record ends before the peak, or less than {CONFIRM_S:g} s '
              'after the roll entered the band) and where the bag is damaged (figures '
              'across a gap are from the samples either side of it).']
    return '\n'.join(lines) + '\n'


def unique_labels(paths: Sequence[Path]) -> list[str]:
    """Names for the bags, unique: the folder name, with as many parent folders as it takes
    to tell two apart (``a/run``, ``b/run``); the same bag given twice gets `` (2)``."""
    parts = [Path(p).resolve().parts for p in paths]
    depth = [1] * len(paths)
    while True:
        labels = ['/'.join(q[-d:]) for q, d in zip(parts, depth)]
        deeper = {j for j, label in enumerate(labels) if depth[j] < len(parts[j]) - 1 and any(
            other == label and parts[k] != parts[j] for k, other in enumerate(labels))}
        for j in deeper:
            depth[j] += 1
        if not deeper:
            break
    seen: dict[str, int] = {}
    out = []
    for label in labels:
        seen[label] = seen.get(label, 0) + 1
        out.append(label if seen[label] == 1 else f'{label} ({seen[label]})')
    return out


def _png_names(labels: Sequence[str]) -> list[str]:
    """File names for the plots, one per label, never the same twice."""
    out: list[str] = []
    for label in labels:
        base = re.sub(r'[^A-Za-z0-9.-]+', '_', label).strip('._')
        name, n = base or 'bag', 2
        while name.lower() in {o.lower() for o in out}:
            name = f'{base}_{n}'
            n += 1
        out.append(name)
    return [f'{name}.png' for name in out]


#: The longest --window: beyond it a bag's times (int64 ns) overflow.
MAX_WINDOW_S = 1e6


def main(argv: list[str] | None = None) -> int:
    """Report on each bag; returns the exit code (2 if a bag gave nothing, or on bad input).

    Nothing is written unless at least one bag gives a drop test, and then only into a new
    folder (:mod:`his_control.analysis.output_dir`).
    """
    parser = argparse.ArgumentParser(prog='his_drop_report',
                                     description=__doc__.split('\n')[0])
    parser.add_argument('bags', nargs='+', type=Path, help='bag folders or .mcap files')
    parser.add_argument('--out', type=Path, default=None,
                        help='a new folder for the plots and drop_report.md (default '
                        './drop_report, or the first free drop_report_N); never one that '
                        'holds anything')
    parser.add_argument('--window', type=float, default=None,
                        help='seconds after the drop to analyse (default: to the end)')
    parser.add_argument('--replay-chain', action='store_true',
                        help='also replay each bag through the chain offline and compare the '
                        'roll estimate and command with the recorded ones')
    args = parser.parse_args(argv)
    if args.window is not None and not (0 < args.window <= MAX_WINDOW_S):
        parser.error(f'--window must be a positive number of seconds, at most {MAX_WINDOW_S:g}')
    try:
        out = plan_output_dir(args.out or Path('drop_report'), default=args.out is None)
    except HisControlError as exc:
        print(f'his_drop_report: {exc}', file=sys.stderr)
        return 2
    results: list[DropResult] = []
    failed = 0
    for path in args.bags:
        try:
            bag = read_bag(path, TOPICS + REPLAY_TOPICS if args.replay_chain else TOPICS)
        except BagReadError as exc:
            print(f'his_drop_report: {exc}', file=sys.stderr)
            failed += 1
            continue
        for damage in bag.damage:
            print(f'his_drop_report: {damage}', file=sys.stderr)
        if args.replay_chain:
            try:
                replay = replay_chain(bag)
                print(f'his_drop_report: {path}: chain replay: {replay.summary()}')
            except HisControlError as exc:
                print(f'his_drop_report: {path}: chain replay: {exc}', file=sys.stderr)
        try:
            result = analyse(bag, args.window)
        except HisControlError as exc:
            print(f'his_drop_report: {exc}', file=sys.stderr)
            failed += 1
            continue
        results.append(result)
    if results:
        for result, label in zip(results, unique_labels([r.bag for r in results])):
            result.name = label
        text = table(results)
        try:
            make_output_dir(out)
            for result, png in zip(results, _png_names([r.label for r in results])):
                plot(result, out / png)
                print(f'his_drop_report: {result.label}: plot {out / png}', file=sys.stderr)
            (out / 'drop_report.md').write_text(text)
        except HisControlError as exc:
            print(f'his_drop_report: {exc}', file=sys.stderr)
            return 2
        except OSError as exc:
            print(f'his_drop_report: cannot write {out}: {exc.strerror}', file=sys.stderr)
            return 2
        print(text, end='')
    return 2 if failed else 0
