#!/usr/bin/env python3
"""Soak (not a test): the closed loop at its default rate, recorded, for minutes; PASS or FAIL.

The graph as separate processes: ``sim_rig`` (real time, ``config/sim_rig.yaml``: 200 Hz
outputs), ``lvdt_left``, ``lvdt_right``, ``roll_estimator``, ``lqr_controller`` (autostart,
mode active, moderate preset) and ``mcap_recorder`` recording every topic of the loop. A drop
test every ``--drop-period`` seconds (``sim_rig/drop_test``, then ``sim_rig/reset`` half a
period later) keeps the loop working. At the end the bag is read back
(:func:`his_control.recording.bag_reader.read_bag`) and checked:

* **messages**: per topic, the messages in the bag against what its publisher says it sent
  between two of its own ``/diagnostics`` (sim_rig ``samples_published`` for its six topics,
  by sample stamp, with the stamps checked contiguous at 5 ms; the drivers'
  ``samples_published``; the estimator's ``samples_paired``; the controller's command counts),
  windowed by the publisher's source timestamps; plus holes in each publisher's sequence
  numbers and the recorder's own loss counters;
* **memory**: RSS of every node process every ``--sample-s``; start/end and the least-squares
  slope after the warm-up;
* **timing**: per window (a minute; 5 s with ``--quick``) the estimate age at command time
  (command stamp less the stamp of the newest estimate published before it) and the command
  interval, median and p99; the rig's real-time factor and overruns;
* **CPU** per node over the run.

Thresholds (:class:`Limits`; why, in its docstring): any lost message FAILs; an RSS slope
above 1024 kB/min (8192 with ``--quick``) FAILs; the last window's median / p99 age or p99
interval worse than 2x the first window's plus 1 ms / 5 ms / 5 ms FAILs; rig samples skipped
(overruns) in the last window more than in the first plus 1 % of a window's samples FAILs;
no drop seen or no active command FAILs (the loop was not closed). ``--quick`` uses 5 s
windows and does not judge the timing drift or the overruns (printed as notes): on a shared
machine 5 s windows measure the neighbours' load more than the loop.

Two clocks. By default the rig runs in real time, as on the hardware, and the soak is a
benchmark of real-time behaviour: a rig that falls behind skips samples (overruns), and a
recorder that falls behind by more than its queues (1000 messages a topic, 5 s at 200 Hz)
loses messages. With ``--sim-time`` the rig runs on its own clock (``publish_clock``,
real-time factor 1) in lock step with the controller (it steps only when the command for its
last sample is in, or after ``lockstep_timeout_s`` = 2 s of wall time, counted as a miss),
every other node on ``use_sim_time`` and the single-threaded executor (as ``his_experiment``
runs the loop in sim time). There the rig never overruns: on a slow or loaded machine its
time just runs slower than the wall clock. Every duration then is rig time: the run's length,
the drop period, the RSS sampling and warm-up, the timing windows; the run waits on rig-time
progress and FAILs only if rig time (nearly) stands still, less than 1 s of it in
``--stall-s`` (60) s of wall time, never on the total wall time it took. The message counts
need no change: they compare each publisher's own counters with the bag, windowed by DDS
source timestamps (wall time in both modes), and the rig's samples by their stamps (rig time
in both). The estimate age and command interval are differences of two stamps, both rig time
in sim time: consistent, but in lock step no latency (the age is 0 when each command came
before the next step); the loop's wall-clock latency is not measured in sim time
(``bench_loop.py`` does). ``test/e2e/test_soak.py`` runs ``--quick --sim-time``.

The recorder is not in the lock step: the rig waits for the controller, not for it. It keeps
up when the machine slows down because the loop slows down with it, not by construction.
Printed: its lag behind the rig (its clock at receipt less the sample stamp; rig time in sim
time). A recorder that takes messages late (its Python thread behind) has 1000 of each topic
queued before it loses one; a recorder process not scheduled at all (its DDS threads too)
loses the reliable topics once their publishers' 100 samples of history are gone (0.5 s of
rig time) and the best-effort LVDT topics (``lvdt/*/raw``, ``lvdt/*/displacement``) sooner
(SIGSTOP of the recorder in sim time: 1.5 s of wall time, 0.4 s of rig time, lost 40 samples
of each best-effort topic and none of the reliable ones; 3 s lost about 190 and 92). Every
such loss FAILs.

    .venv/bin/python bench/soak.py --quick              # ~25 s of loop, thresholds for it
    .venv/bin/python bench/soak.py --quick --sim-time   # 25 s of rig time, lock step
    .venv/bin/python bench/soak.py --minutes 10         # the soak
"""
from __future__ import annotations

import argparse
import math
import os
import re
import struct
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from procstat import cpu_seconds, rss_bytes  # noqa: E402

from his_control.core.params import load_node_yaml  # noqa: E402
from his_control.resources import config_path  # noqa: E402
from his_control.core.units import NS  # noqa: E402

if TYPE_CHECKING:
    from his_control.orchestration.harness import GraphProbe

#: sim_rig's six 200 Hz outputs (one message per published sample)
RIG_TOPICS = ('lvdt/left/raw', 'lvdt/right/raw', 'actuator/state', 'his/pressure/p1',
              'his/pressure/p2', 'sim/truth')
DISPLACEMENT = {'left': 'lvdt/left/displacement', 'right': 'lvdt/right/displacement'}
ESTIMATOR_TOPICS = ('roll/measured', 'roll/estimate', 'roll/estimate/covariance')
COMMAND = 'actuator/speed_cmd'
DIAGNOSTICS = '/diagnostics'
LOOP_TOPICS = (*RIG_TOPICS, *DISPLACEMENT.values(), *ESTIMATOR_TOPICS, COMMAND, DIAGNOSTICS)
#: each node's status name on /diagnostics
STATUS = {'sim_rig': 'sim_rig: rig', 'lvdt_left': 'lvdt_left: sensor',
          'lvdt_right': 'lvdt_right: sensor', 'roll_estimator': 'roll_estimator: estimate',
          'lqr_controller': 'lqr_controller: controller', 'mcap_recorder': 'mcap_recorder: bag'}
NODES = tuple(STATUS)
#: controller command statuses: one published command each (the rest are flags)
COMMAND_STATUSES = ('active', 'passive', 'invalid', 'stale', 'no_actuator')
#: the rig's configured passive drop peak (deg)
PASSIVE_PEAK_DEG = load_node_yaml(config_path('sim_rig.yaml'), 'sim_rig')['drop.target_peak_deg']
#: --sim-time: wall seconds the lock-stepped rig waits for a command before it steps on
LOCKSTEP_TIMEOUT_S = 2.0
#: Sim time: the loop's processes run at this lower CPU priority than the recorder. The rig
#: is in lock step with the controller, the recorder is not: on a saturated machine (the
#: loop and the recorder want about 1.7 of the 2 cores) a recorder starved for a second
#: lost messages (a fresh-clone suite run: 38 sequence gaps, 34 of them on the best-effort
#: raw LVDT topics). Ahead in the queue, it keeps up and the loop, which lock step keeps
#: correct at any pace, slows instead. Real time measures the default priorities.
LOOP_NICE = 5


@dataclass(frozen=True)
class Limits:
    """What FAILs, and why these numbers.

    * Messages: none may be lost in the run, not one (the recorder must keep up at this
      load; a loss is a bug, not noise): the bag's counts and the recorder's own, between
      two statuses of each publisher in the run. The recorder's count over its whole
      recording must equal the holes the bag's sequence numbers show. Holes before the run
      and after it are printed, not judged: in sim time the recorder joins a loop already
      running at 200 Hz (its clock comes from the rig), and while it subscribes to 13 topics
      and fetches five nodes' parameters, about 2600 messages a second come in; a stall of
      a few hundred ms of its transport on a loaded machine loses best-effort samples (a CI
      run: 26 on each of the four LVDT topics, 0 in the run). That is its start-up on a
      busy graph, which its diagnostics report (WARN, 'N messages lost'), not its capacity.
    * Memory: a leak of one 100-byte object per 200 Hz sample is 1.2 MB/min; the bag's
      growing summary (one chunk index a second in the recorder) is about 0.1 MB/min and the
      allocators' steps are a few hundred kB. 1024 kB/min after the warm-up catches the first
      and passes the others; in the quick run the fit spans 15 s, where one allocator step
      of 1-2 MB is already 4-8 MB/min, so it only catches gross leaks (8192 kB/min).
    * Timing: on a shared machine a minute's p99 moves by a few ms (one or two loop periods
      of 5 ms) with the neighbours' load; a drift (a queue building up, work growing per
      message) doubles it and keeps growing. So the last window FAILs if its median age is
      above 2 x first + 1 ms, its p99 age or p99 command interval above 2 x first + 5 ms.
    * Rig overruns (samples the rig skipped, > 50 ms behind): FAIL if the last window has
      more than the first plus 1 % of a window's samples.
    * The loop is closed: drops seen in sim/truth and active commands issued. The drop
      peaks are printed, not judged: how well the loop controls depends on the CPU the
      neighbours leave it (a starved loop goes stale and the drop is nearly passive).
    * ``--quick`` (``judge_timing`` False): 5 s windows hold ~1000 commands, so a p99 is the
      tenth-worst sample, and the first window also holds the start-up; one stall of a
      neighbour's making in the last window (a test suite on the same 2 cores) reads as a
      drift. The quick run judges losses, memory and the closed loop only; its timing
      figures are printed, and the drift is printed as a note (looser limits there: median
      2 x + 5 ms, p99s 3 x + 20 ms). The full run judges the drift.
    """

    mem_slope_kb_min: float = 1024.0
    age_median_factor: float = 2.0
    age_median_slack_ms: float = 1.0
    age_p99_factor: float = 2.0
    age_p99_slack_ms: float = 5.0
    interval_p99_factor: float = 2.0
    interval_p99_slack_ms: float = 5.0
    overrun_fraction: float = 0.01
    judge_timing: bool = True


QUICK_LIMITS = Limits(mem_slope_kb_min=8192.0, age_median_slack_ms=5.0, age_p99_factor=3.0,
                      age_p99_slack_ms=20.0, interval_p99_factor=3.0,
                      interval_p99_slack_ms=20.0, judge_timing=False)


@dataclass
class TopicCount:
    """One topic: messages its publisher says it sent in the window, and the bag's."""

    topic: str
    reference: str           # where the expected count comes from
    expected: int
    recorded: int
    seq_gaps: int = 0        # holes in the publisher's sequence numbers in the window
    stamp_holes: int = 0     # rig topics: missing 5 ms stamps not explained by overruns
    gaps_before: int = 0     # sequence holes before the window (the recorder's start-up)
    gaps_after: int = 0      # and after it (the loop stopping)

    @property
    def lost(self) -> int:
        """Messages expected and not in the bag (negative: more in the bag than sent)."""
        return self.expected - self.recorded


@dataclass
class MemTrend:
    """RSS of one process: first and last sample and the slope after the warm-up."""

    start_kb: float
    end_kb: float
    slope_kb_min: float
    samples: int


@dataclass
class TimingWindow:
    """Loop timing in one window of the run (times in ms)."""

    start_s: float
    commands: int
    age_median_ms: float
    age_p99_ms: float
    interval_median_ms: float
    interval_p99_ms: float
    interval_max_ms: float
    overruns: int
    window_samples: int


@dataclass
class Figures:
    """Everything the verdict looks at (the script measures it; the tests fabricate it)."""

    topics: list[TopicCount]
    recorder: dict[str, int]                  # its own counters
    bag_problems: list[str]
    memory: dict[str, MemTrend]
    timing: list[TimingWindow]
    drop_peaks_deg: list[float]
    cpu_s: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


# --- the verdict ------------------------------------------------------------------------------

def timing_drift(fig: Figures, lim: Limits) -> list[str]:
    """Drift of the loop timing and of the rig overruns, last window against the first."""
    bad: list[str] = []
    if len(fig.timing) < 2:
        return bad
    first, last = fig.timing[0], fig.timing[-1]
    for name, a, b, factor, slack in (
            ('median estimate age', first.age_median_ms, last.age_median_ms,
             lim.age_median_factor, lim.age_median_slack_ms),
            ('p99 estimate age', first.age_p99_ms, last.age_p99_ms,
             lim.age_p99_factor, lim.age_p99_slack_ms),
            ('p99 command interval', first.interval_p99_ms, last.interval_p99_ms,
             lim.interval_p99_factor, lim.interval_p99_slack_ms)):
        if not (math.isfinite(a) and math.isfinite(b)):
            bad.append(f'{name}: no figure in the first or last window')
        elif b > factor * a + slack:
            bad.append(f'{name} drifted: {b:.2f} ms in the last window against '
                       f'{a:.2f} ms in the first (limit {factor * a + slack:.2f})')
    allowed = first.overruns + lim.overrun_fraction * last.window_samples
    if last.overruns > allowed:
        bad.append(f'rig overruns: {last.overruns} samples skipped in the last window '
                   f'against {first.overruns} in the first (limit {allowed:.0f})')
    return bad


def verdict(fig: Figures, lim: Limits) -> list[str]:
    """The reasons to FAIL (empty: PASS); the timing drift only if ``lim.judge_timing``."""
    bad: list[str] = []
    if not fig.topics:
        bad.append('no topic could be checked')
    for t in fig.topics:
        if t.lost or t.seq_gaps or t.stamp_holes:
            bad.append(f'{t.topic}: {t.lost} lost of {t.expected}, {t.seq_gaps} sequence '
                       f'gaps, {t.stamp_holes} stamp holes')
    for key, value in fig.recorder.items():
        if value:
            bad.append(f'recorder {key} = {value}')
    bad.extend(fig.bag_problems)
    for node, m in fig.memory.items():
        if m.samples < 3 or not math.isfinite(m.slope_kb_min):
            bad.append(f'{node}: too few RSS samples after the warm-up ({m.samples})')
        elif m.slope_kb_min > lim.mem_slope_kb_min:
            bad.append(f'{node}: RSS grows {m.slope_kb_min:.0f} kB/min (limit '
                       f'{lim.mem_slope_kb_min:.0f})')
    if len(fig.timing) < 2:
        bad.append(f'{len(fig.timing)} timing windows: need a first and a last')
    else:
        if lim.judge_timing:
            bad.extend(timing_drift(fig, lim))
        if any(w.commands == 0 for w in fig.timing):
            bad.append('a timing window without commands')
    if not fig.drop_peaks_deg:
        bad.append('no drop test seen in sim/truth')
    if fig.info.get('active_commands', 1) <= 0:
        bad.append('the controller issued no active command: the loop was not closed')
    return bad


# --- counting (pure, on arrays from the bag) --------------------------------------------------

def seq_gaps(seqs: np.ndarray) -> int:
    """Holes in a publisher's sequence numbers (each missing number counts once)."""
    if seqs.size == 0:
        return 0
    u = np.unique(seqs)
    return int(u[-1] - u[0] + 1 - u.size)


def gaps_outside(seqs: np.ndarray, inside: np.ndarray, after: np.ndarray) -> tuple[int, int]:
    """Sequence holes outside a window: (before it, after it).

    ``inside``, ``after``: masks of the messages in and past the window. A hole belongs to
    the message that follows it: the one between the last message before the window and the
    first in it is lost before the window (the window's counts start from that message).
    """
    if seqs.size == 0:
        return 0, 0
    order = np.argsort(seqs, kind='stable')
    s, late = seqs[order], after[order]
    keep = np.concatenate(([True], np.diff(s) > 0))       # duplicates are no holes
    s, late = s[keep], late[keep]
    holes = np.concatenate(([0], np.diff(s) - 1))
    n_after = int(np.sum(holes[late]))
    n_before = seq_gaps(seqs) - seq_gaps(seqs[inside]) - n_after
    return n_before, n_after


def count_rig_topic(topic: str, stamps: np.ndarray, seqs: np.ndarray,
                    diag_a: dict[str, Any], diag_b: dict[str, Any],
                    period_ns: int) -> TopicCount:
    """A sim_rig topic between two rig diagnostics (by sample stamp).

    ``diag_*``: 'stamp' (the rig time = stamp of its last published sample), 'published' and
    'overruns' (cumulative). The rig publishes every sample on every topic; each overrun is
    a sample it skipped (stepped, not published).
    """
    sel = (stamps > diag_a['stamp']) & (stamps <= diag_b['stamp'])
    s = np.sort(stamps[sel])
    expected = int(diag_b['published'] - diag_a['published'])
    # The stamps: from the first after diag_a to diag_b's, every period_ns, except skipped.
    span = np.concatenate(([diag_a['stamp']], s, [diag_b['stamp']])) if s.size else \
        np.array([diag_a['stamp'], diag_b['stamp']])
    steps = np.round(np.diff(span) / period_ns).astype(np.int64)
    missing = int(np.sum(np.maximum(steps - 1, 0)))
    skipped = int(diag_b['overruns'] - diag_a['overruns'])
    holes = max(missing - skipped, 0)
    before, after = gaps_outside(seqs, sel, stamps > diag_b['stamp'])
    return TopicCount(topic, 'sim_rig samples_published', expected, int(s.size),
                      seq_gaps(seqs[sel]), holes, before, after)


def count_by_publish_time(topic: str, reference: str, publish_ns: np.ndarray,
                          seqs: np.ndarray, diag_a: dict[str, Any], diag_b: dict[str, Any],
                          key: str | Sequence[str],
                          mask: np.ndarray | None = None) -> TopicCount:
    """Messages published between two diagnostics of their publisher (source timestamps).

    ``key``: the counter(s) in the diagnostics whose difference is the expected count;
    ``mask``: which messages that counter counts (e.g. estimates from pairs, not predictions).
    """
    keys = [key] if isinstance(key, str) else list(key)
    expected = sum(int(diag_b[k]) - int(diag_a[k]) for k in keys)
    sel = (publish_ns > diag_a['publish']) & (publish_ns <= diag_b['publish'])
    counted = sel if mask is None else sel & mask
    before, after = gaps_outside(seqs, sel, publish_ns > diag_b['publish'])
    return TopicCount(topic, reference, expected, int(np.sum(counted)), seq_gaps(seqs[sel]),
                      0, before, after)


def slope_kb_min(t_s: np.ndarray, rss_kb: np.ndarray) -> float:
    """Least-squares slope of RSS over time, kB per minute (NaN with < 3 points)."""
    if t_s.size < 3 or np.ptp(t_s) <= 0:
        return math.nan
    return float(np.polyfit(t_s / 60.0, rss_kb, 1)[0])


def timing_windows(cmd_stamp: np.ndarray, cmd_pub: np.ndarray, est_stamp: np.ndarray,
                   est_pub: np.ndarray, t0_ns: int, t1_ns: int, window_s: float,
                   overruns: list[tuple[int, int]], rate_hz: float) -> list[TimingWindow]:
    """Estimate age at command time and command interval per window of [t0, t1).

    The age of a command: its stamp (when issued) less the stamp (sample time) of the newest
    estimate published before it. ``overruns``: (publish ns, cumulative overruns) of the rig.
    """
    order = np.argsort(est_pub, kind='stable')
    est_pub, est_stamp = est_pub[order], est_stamp[order]
    corder = np.argsort(cmd_stamp, kind='stable')
    cmd_stamp, cmd_pub = cmd_stamp[corder], cmd_pub[corder]
    idx = np.searchsorted(est_pub, cmd_pub, side='right') - 1
    has = idx >= 0
    age = np.full(cmd_stamp.size, np.nan)
    age[has] = (cmd_stamp[has] - est_stamp[idx[has]]) / 1e6
    ov_t = np.array([o[0] for o in overruns], dtype=np.int64)
    ov_n = np.array([o[1] for o in overruns], dtype=np.int64)

    def overruns_at(t: int) -> int:
        if ov_t.size == 0:
            return 0
        i = int(np.searchsorted(ov_t, t, side='right')) - 1
        return int(ov_n[max(i, 0)])

    out = []
    w_ns = int(window_s * NS)
    n = max(1, int((t1_ns - t0_ns) // w_ns))
    for k in range(n):
        a = t0_ns + k * w_ns
        b = a + w_ns if k < n - 1 else t1_ns
        sel = (cmd_stamp >= a) & (cmd_stamp < b)
        ages = age[sel]
        ages = ages[np.isfinite(ages)]
        intervals = np.diff(cmd_stamp[sel]) / 1e6

        def pct(v: np.ndarray, q: float) -> float:
            return float(np.percentile(v, q)) if v.size else math.nan
        out.append(TimingWindow(
            (a - t0_ns) / NS, int(np.sum(sel)), pct(ages, 50), pct(ages, 99),
            pct(intervals, 50), pct(intervals, 99),
            float(intervals.max()) if intervals.size else math.nan,
            overruns_at(b) - overruns_at(a), int(round((b - a) / NS * rate_hz))))
    return out


def drop_peaks(stamps: np.ndarray, roll_rad: np.ndarray, flag: np.ndarray) -> list[float]:
    """Peak |roll| (deg) of each drop: from the flag's rise to its fall (or the end)."""
    order = np.argsort(stamps, kind='stable')
    roll_rad, on = roll_rad[order], flag[order] > 0.5
    rises = np.flatnonzero(on[1:] & ~on[:-1]) + 1
    peaks = []
    for r in rises:
        falls = np.flatnonzero(~on[r:])
        end = r + int(falls[0]) if falls.size else on.size
        if end - r >= 100:            # at least 0.5 s of the drop recorded
            peaks.append(math.degrees(float(np.max(np.abs(roll_rad[r:end])))))
    return peaks


# --- reading the bag --------------------------------------------------------------------------

def header_stamp_ns(data: bytes) -> int:
    """The std_msgs/Header stamp at the start of a CDR message (no decoder needed)."""
    endian = '<' if data[1] & 1 else '>'
    sec, nsec = struct.unpack_from(endian + 'iI', data, 4)
    return sec * NS + nsec


@dataclass
class TopicArrays:
    """What the counting needs of one topic, as arrays."""

    stamp: np.ndarray
    publish: np.ndarray
    seq: np.ndarray
    log: np.ndarray          # the recorder's clock at receipt (rig time in sim time)

    @staticmethod
    def of(messages: list[Any], stamped: bool = True) -> TopicArrays:
        return TopicArrays(
            np.array([header_stamp_ns(m.data) for m in messages] if stamped else
                     [0] * len(messages), dtype=np.int64),
            np.array([m.publish_time_ns for m in messages], dtype=np.int64),
            np.array([m.sequence for m in messages], dtype=np.int64),
            np.array([m.log_time_ns for m in messages], dtype=np.int64))


def read_diagnostics(bag_path: Path) -> tuple[dict[str, list[dict[str, Any]]], Any]:
    """Every node's recorded /diagnostics, per node: values plus stamp, publish, seq."""
    from his_control.recording.bag_reader import read_bag
    bag = read_bag(bag_path, topics=[DIAGNOSTICS])
    by_status = {v: k for k, v in STATUS.items()}
    out: dict[str, list[dict[str, Any]]] = {n: [] for n in NODES}
    for m in bag.on(DIAGNOSTICS):
        arr = bag.decode(m)
        stamp = arr.header.stamp.sec * NS + arr.header.stamp.nanosec
        for st in arr.status:
            node = by_status.get(st.name)
            if node is None:
                continue
            d: dict[str, Any] = {kv.key: kv.value for kv in st.values}
            d.update(stamp=stamp, publish=m.publish_time_ns, seq=m.sequence,
                     level=int.from_bytes(st.level, 'little') if isinstance(st.level, bytes)
                     else int(st.level), message=st.message)
            out[node].append(d)
    return out, bag


def window_diags(diags: list[dict[str, Any]], t0_ns: int,
                 t1_ns: int) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """The first diagnostics published after t0 and the last before t1 (None if not two)."""
    inside = [d for d in diags if t0_ns <= d['publish'] <= t1_ns]
    if len(inside) < 2:
        return None
    return inside[0], inside[-1]


def _int_fields(d: dict[str, Any], keys: Sequence[str]) -> dict[str, Any]:
    return {**d, **{k: int(d[k]) for k in keys}}


def analyse_bag(bag_path: Path, t0_ns: int, t1_ns: int, window_s: float,
                rate_hz: float, rig_span_ns: tuple[int, int] | None = None
                ) -> tuple[list[TopicCount], list[str], list[TimingWindow], list[float],
                           dict[str, Any]]:
    """Counts, problems, timing windows, drop peaks and loop figures from the bag.

    ``t0_ns``, ``t1_ns``: the run, wall time (the diagnostics are picked by their DDS source
    timestamps, wall time in both modes). ``rig_span_ns``: the run in rig time, sim time only;
    then the timing windows are cut in rig time (the command stamps are rig time) and the
    overruns looked up by the rig diagnostics' stamps (rig time) instead of publish times.
    """
    from his_control.recording.bag_reader import read_bag
    problems: list[str] = []
    info: dict[str, Any] = {}
    diags, dbag = read_diagnostics(bag_path)
    problems += [f'bag damage: {d}' for d in dbag.damage]
    if not dbag.ok:
        problems.append('the bag is not complete (a file without its footer)')
    info['messages_read'] = len(dbag.messages)
    info['bag_topics'] = sorted(
        e['topic_metadata']['name']
        for e in (dbag.metadata or {}).get('topics_with_message_count') or [])
    counts: list[TopicCount] = []
    windows = {n: window_diags(diags[n], t0_ns, t1_ns) for n in NODES}
    for n, w in windows.items():
        if w is None:
            problems.append(f'{n}: fewer than two of its /diagnostics in the bag during the run')
    period_ns = int(round(NS / rate_hz))

    # /diagnostics: many publishers; one node's sequence numbers are its publisher's.
    for n in NODES:
        w = windows[n]
        if w is None:
            continue
        seqs = np.array([d['seq'] for d in diags[n] if w[0]['publish'] <= d['publish']
                         <= w[1]['publish']], dtype=np.int64)
        expected = int(seqs.max() - seqs.min() + 1) if seqs.size else 0
        counts.append(TopicCount(f'{DIAGNOSTICS} ({n})', 'its sequence numbers', expected,
                                 int(np.unique(seqs).size), seq_gaps(seqs)))

    # sim_rig's topics, by sample stamp.
    rig = windows['sim_rig']
    truth_stamps = all_truth = np.zeros(0, dtype=np.int64)
    peaks: list[float] = []
    if rig is not None:
        ra, rb = (_int_fields(d, ('samples_published', 'overruns')) for d in rig)
        for d in (ra, rb):
            d['published'] = d['samples_published']
        bag = read_bag(bag_path, topics=RIG_TOPICS)
        info['messages_read'] += len(bag.messages)
        lags = []
        for topic in RIG_TOPICS:
            rig_arr = TopicArrays.of(bag.on(topic))
            counts.append(count_rig_topic(topic, rig_arr.stamp, rig_arr.seq, ra, rb,
                                          period_ns))
            sel = (rig_arr.stamp > ra['stamp']) & (rig_arr.stamp <= rb['stamp'])
            lags.append(rig_arr.log[sel] - rig_arr.stamp[sel])
            if topic == 'sim/truth':
                truth_stamps = np.sort(rig_arr.stamp[sel])
                all_truth = np.sort(rig_arr.stamp)
                decoded = [bag.decode(m) for m in bag.on(topic)]
                peaks = drop_peaks(rig_arr.stamp, np.array([d.position[0] for d in decoded]),
                                   np.array([d.position[6] for d in decoded]))
        # How far the recorder was behind the rig: its clock at receipt less the sample's
        # stamp (wall ms in real time, rig ms in sim time); its queues are 1000 deep (5 s of
        # samples at 200 Hz), the reliable publishers' histories 100 (0.5 s).
        lag = np.concatenate(lags) / 1e6 if lags else np.zeros(0)
        if lag.size:
            info['recorder_lag_ms'] = (float(np.median(lag)), float(np.percentile(lag, 99)),
                                       float(lag.max()))
        info['rig'] = {'real_time_factor': rb.get('real_time_factor', 'n/a'),
                       'overruns': rb['overruns'], 'samples_published': rb['published'],
                       'lockstep_misses': rb.get('lockstep_misses', 'n/a'),
                       'lockstep_misses_in_run': (
                           int(rb['lockstep_misses']) - int(ra['lockstep_misses'])
                           if 'lockstep_misses' in ra and 'lockstep_misses' in rb else 'n/a'),
                       'commands_rejected': rb.get('commands_rejected', 'n/a'),
                       'command_timed_out': rb.get('command_timed_out', 'n/a')}
        when = 'publish' if rig_span_ns is None else 'stamp'
        info['overruns'] = [(d[when], int(d['overruns'])) for d in diags['sim_rig']]
        del bag

    bag = read_bag(bag_path, topics=[*DISPLACEMENT.values(), *ESTIMATOR_TOPICS, COMMAND])
    info['messages_read'] += len(bag.messages)
    arrays = {t: TopicArrays.of(bag.on(t), stamped=t != 'roll/estimate/covariance')
              for t in [*DISPLACEMENT.values(), *ESTIMATOR_TOPICS, COMMAND]}
    del bag
    loop: dict[str, Any] = {}
    for side, topic in DISPLACEMENT.items():
        w = windows[f'lvdt_{side}']
        if w is None:
            continue
        a, b = (_int_fields(d, ('samples_published', 'samples_received')) for d in w)
        counts.append(count_by_publish_time(topic, f'lvdt_{side} samples_published',
                                            arrays[topic].publish, arrays[topic].seq, a, b,
                                            'samples_published'))
        if truth_stamps.size:
            # Loop (not recorder) figure: rig samples in the window its driver never published.
            got = np.isin(truth_stamps, arrays[topic].stamp)
            sel = (truth_stamps > a['stamp']) & (truth_stamps <= b['stamp'])
            loop[f'lvdt_{side}: rig samples not published'] = int(np.sum(sel & ~got))
    est = windows['roll_estimator']
    estimate = arrays['roll/estimate']
    # An estimate from a pair carries a rig sample's stamp, on the rig's 5 ms grid (whether
    # or not that sample reached the bag); a prediction's stamp is off it.
    from_pair = (estimate.stamp - all_truth[0]) % period_ns == 0 if all_truth.size else \
        np.ones(estimate.stamp.size, dtype=bool)
    if est is not None:
        a, b = (_int_fields(d, ('samples_paired', 'samples_refused', 'unmatched_dropped'))
                for d in est)
        for topic in ESTIMATOR_TOPICS:
            arr = arrays[topic]
            if topic == 'roll/estimate':
                counts.append(count_by_publish_time(topic, 'roll_estimator samples_paired',
                                                    arr.publish, arr.seq, a, b,
                                                    'samples_paired', from_pair))
            elif topic == 'roll/measured':
                counts.append(count_by_publish_time(topic, 'roll_estimator samples_paired',
                                                    arr.publish, arr.seq, a, b,
                                                    'samples_paired'))
            else:
                # One covariance per estimate (pairs and predictions): the bag's estimates.
                sel = (estimate.publish > a['publish']) & (estimate.publish <= b['publish'])
                t = count_by_publish_time(topic, 'roll/estimate in the bag', arr.publish,
                                          arr.seq, a, b, 'samples_paired')
                t.expected = int(np.sum(sel))
                counts.append(t)
        sel = (estimate.publish > a['publish']) & (estimate.publish <= b['publish'])
        loop['roll_estimator: predictions (no measurement)'] = int(np.sum(sel & ~from_pair))
        loop['roll_estimator: samples refused'] = b['samples_refused'] - a['samples_refused']
        loop['roll_estimator: unmatched samples dropped'] = \
            b['unmatched_dropped'] - a['unmatched_dropped']
        if truth_stamps.size:
            sel_t = (truth_stamps > a['stamp']) & (truth_stamps <= b['stamp'])
            loop['roll_estimator: rig samples without a pair'] = int(np.sum(
                sel_t & ~np.isin(truth_stamps, estimate.stamp)))
    ctrl = windows['lqr_controller']
    cmd = arrays[COMMAND]
    if ctrl is not None:
        a, b = (_int_fields(d, COMMAND_STATUSES) for d in ctrl)
        counts.append(count_by_publish_time(COMMAND, 'lqr_controller command counts',
                                            cmd.publish, cmd.seq, a, b, COMMAND_STATUSES))
        loop['lqr_controller: stale (watchdog) commands'] = b['stale'] - a['stale']
        info['active_commands'] = b['active'] - a['active']
        loop['lqr_controller: active commands'] = info['active_commands']
        loop['lqr_controller: not active (passive/invalid/no_actuator)'] = sum(
            b[k] - a[k] for k in ('passive', 'invalid', 'no_actuator'))
        answered = sum(b[k] - a[k] for k in COMMAND_STATUSES if k != 'stale')
        sel = (estimate.publish > a['publish']) & (estimate.publish <= b['publish'])
        loop['lqr_controller: estimates unanswered (+-2 at the window edges)'] = \
            int(np.sum(sel)) - answered
        loop['lqr_controller: max estimate age it reported (ms)'] = max(
            (float(d['estimate_age_max_ms']) for d in diags['lqr_controller']
             if 'estimate_age_max_ms' in d and t0_ns <= d['publish'] <= t1_ns),
            default=math.nan)
    info['loop'] = loop
    rec = windows['mcap_recorder']
    if rec is not None:
        info['recorder_last'] = diags['mcap_recorder'][-1]
        info['recorder_window'] = rec
    w0, w1 = (t0_ns, t1_ns) if rig_span_ns is None else rig_span_ns
    timing = timing_windows(cmd.stamp, cmd.publish, estimate.stamp, estimate.publish, w0, w1,
                            window_s, info.get('overruns', []), rate_hz)
    return counts, problems, timing, peaks, info


# --- running the graph ------------------------------------------------------------------------

def status_value(probe: GraphProbe, node: str, key: str) -> str | None:
    """A value of the newest status of ``node`` (its status name: :data:`STATUS`)."""
    return probe.value(STATUS[node], key)


def recorder_written(probe: GraphProbe) -> list[int]:
    """The recorder's ``messages_written`` of each of its statuses heard."""
    return [int(d.values['messages_written']) for d in probe.diags_of(STATUS['mcap_recorder'])
            if 'messages_written' in d.values]


class RunClock:
    """The run's time line, seconds since :meth:`start`: the wall clock (real time) or the
    rig's clock (sim time: the harness's :class:`RigClock` on the newest ``/clock``).

    In sim time :meth:`check` raises when rig time stands still: less than ``progress_s`` of
    rig time in ``stall_s`` of wall time. A lock-stepped rig whose commands do not come
    steps once per ``lockstep_timeout_s`` (2 s: 2.5 ms of rig time a second), so a loop that
    stopped answering is caught as well as a rig that stopped; a merely slow machine (the
    rig at a tenth of real time: 6 s of rig time a minute) is not.
    """

    def __init__(self, probe: GraphProbe, sim_time: bool, stall_s: float,
                 progress_s: float = 1.0) -> None:
        from his_control.orchestration.harness import RigClock
        self.probe = probe
        self.rig = RigClock(probe, lambda: probe.rig_ns, stall_s, progress_s) \
            if sim_time else None
        self.wall0 = 0.0

    def start(self) -> None:
        self.wall0 = time.monotonic()
        if self.rig is not None:
            if self.probe.rig_ns is None:
                raise RuntimeError('no /clock heard from sim_rig')
            self.rig.start()

    def span_ns(self) -> tuple[int, int] | None:
        """The run's rig time span (sim time), or None."""
        return None if self.rig is None else (self.rig.start_ns, self.rig.heard_ns())

    def now(self) -> float:
        """Seconds of the run: wall or rig."""
        if self.rig is None:
            return time.monotonic() - self.wall0
        return self.rig.elapsed_s()

    def check(self) -> None:
        """Sim time: RuntimeError if rig time has stood still for ``stall_s`` of wall time."""
        why = None if self.rig is None else self.rig.stalled()
        if why is not None:
            raise RuntimeError(
                f'{why}, at {self.now():.2f} s of the run (rig lockstep_misses '
                f'{status_value(self.probe, "sim_rig", "lockstep_misses")})')


def rig_params(sim_time: bool) -> dict[str, object]:
    """sim_rig's parameters besides its config file: sim time in lock step, or none."""
    if not sim_time:
        return {}
    from his_control.orchestration.description import lockstep_rig
    return {**lockstep_rig(LOCKSTEP_TIMEOUT_S), 'executor': 'single'}


def node_params(sim_time: bool) -> dict[str, object]:
    """The other nodes' parameters besides their own: sim time on the single-threaded
    executor (as his_experiment: on the events executor its lock-stepped loop outran the
    single-threaded sweep's intake; here the recorder's), or none."""
    return {'use_sim_time': True, 'executor': 'single'} if sim_time else {}


def start_loop(graph: Any, bag: Path, sim_time: bool = False) -> dict[str, Any]:
    """The loop's five nodes and (real time) the recorder, as separate processes.

    In sim time the loop runs at :data:`LOOP_NICE`, and the recorder is started later
    (:func:`start_recorder`), once the loop runs:
    before the first ``/clock`` it has no time to log a message with and drops it
    (``dropped_before_clock``), and until its commands come the lock-stepped rig steps (and
    publishes ``/clock``) only once every ``lockstep_timeout_s``.
    """
    from his_control.orchestration import description
    procs = description.start_loop(
        graph, common=node_params(sim_time), rig=rig_params(sim_time), params={
            'lqr_controller': {'autostart': True, 'mode': 'active', 'design.preset': 'moderate'}},
        nice=LOOP_NICE if sim_time else 0)
    if not sim_time:
        procs['mcap_recorder'] = start_recorder(graph, bag, sim_time)
    return procs


def start_recorder(graph: Any, bag: Path, sim_time: bool) -> Any:
    """The recorder on every topic of the loop."""
    clock = 'sim time, lock step' if sim_time else 'real time'
    return graph.start('mcap_recorder', params={
        **({'use_sim_time': True} if sim_time else {}),
        'topics': ','.join(LOOP_TOPICS), 'output': str(bag),
        'description': f'bench/soak.py: the closed loop at its default rate ({clock})'})


def wait_ready(probe: GraphProbe, graph: Any, timeout_s: float, recorder: bool = True,
               per_stage: bool = False) -> None:
    """Until the rig answers, the estimate tracks, the controller is active, all recorded.

    ``recorder`` False: the loop only. ``per_stage``: ``timeout_s`` runs afresh whenever
    the condition waited for changes (a slow start-up that progresses does not FAIL).
    """
    deadline = time.monotonic() + timeout_s
    waiting = ''

    def ready() -> tuple[bool, str]:
        if not (probe.drop.service_is_ready() and probe.reset.service_is_ready()):
            return False, 'sim_rig services'
        if status_value(probe, 'roll_estimator', 'status') != 'tracking':
            return False, 'roll_estimator tracking'
        if status_value(probe, 'lqr_controller', 'lifecycle_active') != 'True' or \
                status_value(probe, 'lqr_controller', 'mode') != 'active':
            return False, 'lqr_controller active'
        if recorder and status_value(probe, 'mcap_recorder', 'topics') != \
                str(len(LOOP_TOPICS)):
            return False, f'mcap_recorder subscribed to all {len(LOOP_TOPICS)} topics'
        return True, ''
    while True:
        ok, what = ready()
        if ok:
            return
        if per_stage and what != waiting:
            waiting, deadline = what, time.monotonic() + timeout_s
        if time.monotonic() > deadline:
            raise RuntimeError(f'timed out after {timeout_s:.0f} s waiting for {what}')
        graph.check_alive()
        probe.spin_for(0.1)


def drain_recorder(probe: GraphProbe, graph: Any, quiet_s: float = 30.0) -> None:
    """With the loop stopped: until the recorder has written what it has received.

    Two of its diagnostics (once a second) in a row with no more written between them than
    its own diagnostics; a recorder still behind at the stop would otherwise lose what it
    had not taken yet when it is stopped, and the soak would count that as lost. Gives up
    (the counts will show it) when no diagnostics of it come for ``quiet_s``.
    """
    probe.spin_for(1.0)
    start = len(recorder_written(probe))
    seen, last_heard = start, time.monotonic()
    while time.monotonic() - last_heard < quiet_s:
        probe.spin_for(0.1)
        w = recorder_written(probe)
        if len(w) > seen:
            seen, last_heard = len(w), time.monotonic()
            if len(w) >= start + 2 and w[-1] - w[-2] <= 2:
                return
        graph.check_alive()


def run(args: argparse.Namespace, work: Path) -> Figures:
    """Run the loop, sample the processes, stop, read the bag: the figures."""
    import rclpy
    from rclpy.context import Context
    from his_control.domains import claim_domain
    from his_control.orchestration.graph import Graph
    from his_control.orchestration.harness import GraphProbe

    bag_path = work / 'bag'
    claim = claim_domain()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=claim.domain_id)
    probe = None
    rss: dict[str, list[tuple[float, float]]] = {n: [] for n in NODES}
    sim = bool(args.sim_time)
    rig_span: tuple[int, int] | None = None
    try:
        with Graph(claim.domain_id, work / 'logs') as graph:
            procs = start_loop(graph, bag_path, sim)
            probe = GraphProbe(ctx, graph, 'soak_probe', param_nodes=(), clock=sim)
            if sim:
                # Start-up is no capacity test: each stage may take its time on a loaded
                # machine, as long as the next one is reached within the timeout.
                wait_ready(probe, graph, 180.0, recorder=False, per_stage=True)
                procs['mcap_recorder'] = start_recorder(graph, bag_path, sim)
                wait_ready(probe, graph, 180.0, per_stage=True)
            else:
                wait_ready(probe, graph, 90.0)
            probe.spin_for(1.0)                 # the recorder's late matches settle
            pids = {n: p.popen.pid for n, p in procs.items()}
            cpu0 = {n: cpu_seconds(pid) for n, pid in pids.items()}
            t0_ns = time.time_ns()
            clock = RunClock(probe, sim, args.stall_s)
            clock.start()
            duration = args.seconds
            next_sample = 0.0
            next_drop, resetting = 2.0, False
            drops = 0
            while True:
                now = clock.now()
                if now >= duration:
                    break
                if now >= next_sample:
                    for n, pid in pids.items():
                        rss[n].append((now, rss_bytes(pid) / 1024))
                    next_sample += args.sample_s
                if now >= next_drop and now < duration - 1.0:
                    if resetting:
                        probe.call_later('sim_rig/reset', probe.reset)
                    else:
                        probe.call_later('sim_rig/drop_test', probe.drop)
                        drops += 1
                    resetting = not resetting
                    next_drop += args.drop_period / 2
                graph.check_alive()
                clock.check()
                probe.spin_for(min(0.05, max(0.0, min(next_sample, next_drop) - clock.now())))
            t1_ns = time.time_ns()
            rig_span = clock.span_ns()
            end = clock.now()
            for n, pid in pids.items():
                rss[n].append((end, rss_bytes(pid) / 1024))
            cpu = {n: cpu_seconds(pid) - cpu0[n] for n, pid in pids.items()}
            elapsed = time.monotonic() - clock.wall0
            run_s = end if sim else elapsed
            probe.spin_for(0.3)
            # The loop first, then the recorder: everything sent reaches the bag first.
            for n in ('sim_rig', 'lvdt_left', 'lvdt_right', 'roll_estimator',
                      'lqr_controller'):
                graph.stop_node(procs[n])
            drain_recorder(probe, graph)
            graph.stop_node(procs['mcap_recorder'])
            rec_log = procs['mcap_recorder'].log_path.read_text(errors='replace')
    finally:
        if probe is not None:
            probe.close()
        rclpy.try_shutdown(context=ctx)
        claim.release()

    counts, problems, timing, peaks, info = analyse_bag(bag_path, t0_ns, t1_ns,
                                                        args.window_s, args.rate_hz, rig_span)
    closed = re.findall(r'closed .*: (\d+) messages on (\d+) topics, (\d+) lost$', rec_log,
                        re.MULTILINE)
    recorder: dict[str, int] = {}
    if not closed:
        problems.append('the recorder did not report a clean close in its log')
    else:
        written, _topics, lost = (int(v) for v in closed[-1])
        info['recorder_lost_total'] = lost
        info['messages_written'] = written
        holes = sum(t.seq_gaps + t.gaps_before + t.gaps_after for t in counts)
        if lost != holes:
            problems.append(f'the recorder counted {lost} messages lost over the recording, '
                            f'the bag has {holes} holes in its sequence numbers')
        if written != info.get('messages_read'):
            problems.append(f'the recorder wrote {written} messages, the bag reads '
                            f'{info.get("messages_read")}')
    last = info.get('recorder_last', {})
    rec_window = info.get('recorder_window')
    # Its losses in the run (between its first and last status in it), like the bag's counts;
    # those of its start-up and of the stopping are printed beside (see Limits).
    gaps_total = int(last.get('lost_sequence_gaps', 0))
    recorder['lost_sequence_gaps'] = gaps_total if rec_window is None else \
        int(rec_window[1].get('lost_sequence_gaps', 0)) - \
        int(rec_window[0].get('lost_sequence_gaps', 0))
    recorder['write_errors'] = int(last.get('write_errors', 0))
    # Messages that came before the recorder's first /clock (sim time: it has no time to log
    # them with; real time: always 0). Its clock never goes back to 0 once set, so they are
    # all from the start-up, before the run and outside every count; judged in the run (the
    # recorder's diagnostics at its start and end), the start-up's printed beside it.
    before_clock = int(last.get('dropped_before_clock', 0))
    if rec_window is not None:
        recorder['dropped_before_clock'] = before_clock - int(
            rec_window[0].get('dropped_before_clock', 0))
    else:
        recorder['dropped_before_clock'] = before_clock
    info['recorder_dropped_before_clock_total'] = before_clock
    info['recorder_lost_by_topic'] = last.get('lost_by_topic', 'n/a')
    skipped = last.get('skipped_topics', 'none')
    if skipped != 'none':
        problems.append(f'recorder skipped topics: {skipped}')
    missing = [t for t in LOOP_TOPICS if '/' + t.lstrip('/') not in info.get('bag_topics', [])]
    if missing:
        problems.append(f'topics not in the bag: {", ".join(missing)}')
    info['bag_mb'] = sum(f.stat().st_size for f in bag_path.iterdir()) / 1e6
    info['elapsed_s'] = elapsed
    info['run_s'] = run_s
    info['drops'] = drops
    info['rss_trace'] = {}
    for n, samples in rss.items():
        marks = np.arange(0.0, run_s + 1e-9, args.window_s)
        info['rss_trace'][n] = [next((kb for t, kb in samples if t >= m), samples[-1][1])
                                for m in marks] + [samples[-1][1]]
    memory = {}
    for n, samples in rss.items():
        t = np.array([s[0] for s in samples])
        kb = np.array([s[1] for s in samples])
        after = t >= args.warmup_s
        memory[n] = MemTrend(float(kb[0]) if kb.size else math.nan,
                             float(kb[-1]) if kb.size else math.nan,
                             slope_kb_min(t[after], kb[after]), int(np.sum(after)))
    return Figures(counts, recorder, problems, memory, timing, peaks, cpu, info)


# --- the report -------------------------------------------------------------------------------

def report(fig: Figures, args: argparse.Namespace, lim: Limits) -> list[str]:
    """Print the tables and the verdict; the reasons to FAIL."""
    info = fig.info
    sim = bool(getattr(args, 'sim_time', False))
    mode = ' (--quick: a short run, thresholds adapted)' if args.quick else ''
    rig_clock = (f'sim time in lock step (real-time factor 1, lockstep_timeout_s '
                 f'{LOCKSTEP_TIMEOUT_S:g})' if sim else 'real time')
    run_s = info.get('run_s', info.get('elapsed_s', 0))
    span = f'{run_s / 60:.2f} min of rig time' if sim else \
        f'{info.get("elapsed_s", 0) / 60:.2f} min'
    rig_s = ' of rig time' if sim else ''
    print(f'soak{mode}: sim_rig {rig_clock} {args.rate_hz:g} Hz, lvdt_left, lvdt_right, '
          'roll_estimator, lqr_controller (active, moderate), mcap_recorder on '
          f'{len(LOOP_TOPICS)} topics; {span}, '
          f'{info.get("drops", 0)} drop tests every {args.drop_period:g} s{rig_s}, '
          f'{os.cpu_count()} cores')
    if sim:
        elapsed = info.get('elapsed_s', 0.0)
        print(f'sim time: {run_s:.1f} s of rig time in {elapsed:.1f} s of wall time (rig '
              f'time at {run_s / max(elapsed, 1e-9):.2f} x the wall clock); every duration '
              'below is rig time, except CPU (wall)')
    print()
    print('messages: the bag against what each publisher says it sent (between two of its '
          '/diagnostics)')
    print('| topic | expected | from | in bag | lost | sequence gaps | stamp holes | '
          'gaps before the run | gaps after it |')
    print('|---|---|---|---|---|---|---|---|---|')
    for t in fig.topics:
        print(f'| {t.topic} | {t.expected} | {t.reference} | {t.recorded} | {t.lost} | '
              f'{t.seq_gaps} | {t.stamp_holes} | {t.gaps_before} | {t.gaps_after} |')
    total_lost = sum(max(t.lost, 0) + t.seq_gaps + t.stamp_holes for t in fig.topics)
    print(f'| **all** | {sum(t.expected for t in fig.topics)} | | '
          f'{sum(t.recorded for t in fig.topics)} | {total_lost} | | | '
          f'{sum(t.gaps_before for t in fig.topics)} | '
          f'{sum(t.gaps_after for t in fig.topics)} |')
    print()
    rec = ', '.join(f'{k} {v}' for k, v in fig.recorder.items())
    print(f'recorder (its own counters, in the run): {rec}; over the whole recording: lost '
          f'{info.get("recorder_lost_total", "?")} (by topic: '
          f'{info.get("recorder_lost_by_topic", "n/a")}), {info.get("messages_written", "?")} '
          f'messages written, bag {info.get("bag_mb", 0):.1f} MB')
    outside = sum(t.gaps_before + t.gaps_after for t in fig.topics)
    if outside:
        print(f'note: {outside} messages lost outside the run, not judged: '
              + ', '.join(f'{t.topic} {t.gaps_before} before, {t.gaps_after} after'
                          for t in fig.topics if t.gaps_before or t.gaps_after)
              + ' (see Limits: the recorder joins a running loop)')
    if 'recorder_lag_ms' in info:
        med, p99, worst = info['recorder_lag_ms']
        print(f'recorder lag behind the rig (its clock at receipt less the sample stamp, '
              f'{"rig" if sim else "wall"} time, rig topics): median {med:.1f} ms, p99 '
              f'{p99:.1f} ms, max {worst:.1f} ms (its queues: 1000 messages, 5 s at '
              f'{args.rate_hz:g} Hz; the reliable publishers keep 100, 0.5 s)')
    if sim and 'recorder_dropped_before_clock_total' in info:
        print('recorder: dropped_before_clock is judged in the run; over the whole recording '
              f'{info["recorder_dropped_before_clock_total"]} (all at the start-up: '
              'messages that came before its first /clock, before the run)')
    rig = info.get('rig', {})
    misses = f', lockstep misses (no command within {LOCKSTEP_TIMEOUT_S:g} s, stepped on) ' \
        f'{rig.get("lockstep_misses_in_run", "n/a")} in the run, ' \
        f'{rig.get("lockstep_misses", "n/a")} with the start-up' if sim else ''
    print(f'rig: real_time_factor {rig.get("real_time_factor", "n/a")}, overruns (samples '
          f'skipped) {rig.get("overruns", "n/a")} of {rig.get("samples_published", "n/a")} '
          f'published, commands rejected {rig.get("commands_rejected", "n/a")}{misses}')
    print()
    print('loop (not recorder) figures, in the same windows:')
    print('| what | value |')
    print('|---|---|')
    for k, v in info.get('loop', {}).items():
        print(f'| {k} | {v:.2f} |' if isinstance(v, float) else f'| {k} | {v} |')
    print(f'| messages written (recorder) / read back | {info.get("messages_written", "?")} / '
          f'{info.get("messages_read", "?")} |')
    peaks = fig.drop_peaks_deg
    if peaks:
        print(f'| drop peaks, first / last / max (deg; passive {PASSIVE_PEAK_DEG}) | '
              f'{peaks[0]:.2f} / {peaks[-1]:.2f} / {max(peaks):.2f} ({len(peaks)} drops) |')
    print()
    print(f'timing per {args.window_s:g} s window{rig_s}: estimate age at command time, '
          'command interval (ms)')
    if sim:
        print('(sim time: both are differences of two stamps on the rig\'s clock, so '
              'consistent; in lock step the age is no latency: 0 when every command came '
              'before the next step. The wall-clock latency of the loop: n/a in sim time, '
              'see bench/bench_loop.py)')
    print('| window (s) | commands | age median | age p99 | interval median | interval p99 '
          '| interval max | rig overruns |')
    print('|---|---|---|---|---|---|---|---|')
    for w in fig.timing:
        print(f'| {w.start_s:.0f} | {w.commands} | {w.age_median_ms:.2f} | '
              f'{w.age_p99_ms:.2f} | {w.interval_median_ms:.2f} | {w.interval_p99_ms:.2f} | '
              f'{w.interval_max_ms:.1f} | {w.overruns} |')
    print()
    per = 'kB per rig minute' if sim else 'kB/min'
    print(f'processes (RSS slope after {args.warmup_s:g} s{rig_s} of warm-up, CPU over the '
          f'run{" in wall time" if sim else ""})')
    print(f'| node | RSS start (MB) | RSS end (MB) | slope ({per}) | CPU (s) | '
          f'CPU (% of a core) | RSS every {args.window_s:g} s{rig_s} (MB) |')
    print('|---|---|---|---|---|---|---|')
    for n, m in fig.memory.items():
        cpu = fig.cpu_s.get(n, math.nan)
        trace = ' '.join(f'{kb / 1024:.1f}' for kb in info.get('rss_trace', {}).get(n, []))
        print(f'| {n} | {m.start_kb / 1024:.1f} | {m.end_kb / 1024:.1f} | '
              f'{m.slope_kb_min:.0f} | {cpu:.1f} | '
              f'{100 * cpu / max(info.get("elapsed_s", 1.0), 1e-9):.0f} % | {trace} |')
    print()
    judged = '' if lim.judge_timing else ' (not judged with --quick: notes only)'
    print(f'thresholds: no message lost; RSS slope <= {lim.mem_slope_kb_min:.0f} kB/min; last '
          f'window median age <= {lim.age_median_factor:g} x first + '
          f'{lim.age_median_slack_ms:g} ms, p99 age and p99 interval <= '
          f'{lim.age_p99_factor:g} x first + {lim.age_p99_slack_ms:g} ms; overruns in the '
          f'last window <= first + {100 * lim.overrun_fraction:g} % of its samples{judged}; '
          'drops seen and active commands issued')
    if not lim.judge_timing:
        for note in timing_drift(fig, lim):
            print(f'timing note: {note}')
    bad = verdict(fig, lim)
    print('verdict: PASS' if not bad else 'verdict: FAIL: ' + '; '.join(bad))
    return bad


def main(argv: list[str] | None = None) -> int:
    """Run the soak; 0 on PASS, 1 on FAIL."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true',
                        help='about 25 s of loop (5 s windows, 8 s warm-up, drops every 8 s)')
    parser.add_argument('--sim-time', action='store_true',
                        help='the rig on its own clock in lock step with the controller, the '
                        'other nodes on use_sim_time: every duration is rig time and the rig '
                        'never overruns (default: real time, the benchmark of real-time '
                        'behaviour)')
    parser.add_argument('--stall-s', type=float, default=60.0,
                        help='--sim-time: FAIL when rig time advances less than 1 s in this '
                        'many seconds of wall time')
    parser.add_argument('--minutes', type=float, default=10.0, help='length of the soak')
    parser.add_argument('--drop-period', type=float, default=20.0,
                        help='a drop test this often (s); the rig is reset half-way')
    parser.add_argument('--sample-s', type=float, default=5.0, help='RSS sampling period (s)')
    parser.add_argument('--keep', type=Path, default=None,
                        help='keep the bag and the node logs in this folder (new)')
    args = parser.parse_args(argv)
    if not (args.minutes > 0 and math.isfinite(args.minutes)):
        parser.error('--minutes must be positive')
    if not (args.stall_s > 0 and math.isfinite(args.stall_s)):
        parser.error('--stall-s must be positive')
    args.rate_hz = 200.0               # config/sim_rig.yaml publish_rate_hz (not overridden)
    if args.quick:
        args.seconds, args.window_s, args.warmup_s = 25.0, 5.0, 8.0
        args.drop_period, args.sample_s = 8.0, 1.0
        lim = QUICK_LIMITS
    else:
        args.seconds = 60.0 * args.minutes
        args.window_s = 60.0 if args.seconds >= 180 else args.seconds / 3
        args.warmup_s = min(60.0, args.seconds / 4)
        lim = Limits()
    try:
        if args.keep is not None:
            args.keep.mkdir(parents=True, exist_ok=False)
            fig = run(args, args.keep)
        else:
            with tempfile.TemporaryDirectory(prefix='soak_') as work:
                fig = run(args, Path(work))
    except (RuntimeError, FileNotFoundError) as exc:
        # A node died or never got ready: that is a FAIL of the soak too.
        print(f'verdict: FAIL: {exc}', flush=True)
        return 1
    sys.stdout.flush()
    bad = report(fig, args, lim)
    return 1 if bad else 0


if __name__ == '__main__':
    sys.exit(main())
