"""bench/soak.py: its quick run passes with nothing lost, and its verdict fails when it should.

The quick run is the whole soak shortened to 25 s of rig time (the graph as separate
processes, the recorder, the bag read back), in sim time (``--sim-time``): the rig runs on its
own clock in lock step with the controller, so it never overruns, and on a slow or loaded
machine its time just runs slower than the wall clock. The real-time soak (the default) is a
benchmark of real-time behaviour and is not run here: whether a real-time rig keeps up
depends on the machine's speed and load, which no test may depend on (on a loaded 2-core CI
machine it did not). The other tests feed the script's own counting and verdict functions
fabricated figures: a lost message, a sequence gap, a stamp hole, recorder loss counters,
memory growth, timing drift, a loop that is not closed each make it FAIL, and ``main`` then
exits 1. The quick run does not judge the timing drift (a neighbour's load in its 5 s windows
reads as one); it still fails on every loss, memory and the closed loop.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import re
import subprocess
import sys
from pathlib import Path
from types import ModuleType, SimpleNamespace
from typing import Any

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[2] / 'bench' / 'soak.py'


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location('bench_soak_under_test', SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module          # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


soak = _load()


def message_rows(stdout: str) -> dict[str, list[str]]:
    """The rows of the messages table: topic -> the other cells."""
    rows: dict[str, list[str]] = {}
    in_table = False
    for line in stdout.splitlines():
        if line.startswith('| topic | expected |'):
            in_table = True
            continue
        if in_table:
            if not line.startswith('|'):
                break
            cells = [c.strip() for c in line.strip('|').split('|')]
            if cells[0].startswith('---'):
                continue
            rows[cells[0]] = cells[1:]
    return rows


def test_quick_soak_passes_and_loses_nothing(tmp_path: Path) -> None:
    """25 s of rig time in sim time: not one message lost, memory flat, the loop closed.

    The soak waits on rig time and FAILs by itself when rig time stands still (less than 1 s
    of it in 60 s of wall time) or a start-up stage makes no progress for 180 s; the timeout
    here only guards against a hang of the script itself (on 2 cores shared with other work
    it took 1.3-1.6 min, with two more busy loops on them 1.9-2.6 min).
    """
    result = subprocess.run([sys.executable, str(SCRIPT), '--quick', '--sim-time'],
                            cwd=tmp_path, capture_output=True, text=True, timeout=1800)
    out = result.stdout
    print(out)                                # the figures, in the log of a passing run too
    assert result.returncode == 0, out[-4000:] + result.stderr[-2000:]
    assert 'verdict: PASS' in out
    rows = message_rows(out)
    for topic in soak.LOOP_TOPICS:
        if topic != soak.DIAGNOSTICS:
            assert topic in rows, f'no row for {topic}'
    for node in soak.NODES:
        assert f'/diagnostics ({node})' in rows
    for topic, (expected, _src, in_bag, lost, gaps, holes, before, after) in rows.items():
        # Holes before and after the run are the recorder's start-up on a running loop and
        # the stopping: printed (and checked against its own count by the soak), not judged.
        assert int(before) >= 0 and int(after) >= 0, topic
        if topic == '**all**':
            assert lost == '0'
            continue
        assert int(expected) > 0, topic
        assert (in_bag, lost, gaps, holes) == (expected, '0', '0', '0'), topic
    # 200 Hz for 25 s of rig time: each rig topic holds about 5000 samples between its
    # diagnostics (less the rig time between the run's ends and the diagnostics nearest them).
    assert 4000 <= int(rows['sim/truth'][0]) <= 5200
    assert re.search(r'lost_sequence_gaps 0, write_errors 0, dropped_before_clock 0', out)
    assert re.search(r'overruns \(samples skipped\) 0 of', out)  # lock step: none, ever


# --- the verdict on fabricated figures -------------------------------------------------------

def good_figures() -> Any:
    topics = [soak.TopicCount(t, 'fabricated', 12000, 12000) for t in soak.RIG_TOPICS]
    memory = {n: soak.MemTrend(70000.0, 70100.0, 10.0, 100) for n in soak.NODES}
    window = soak.TimingWindow(0.0, 12000, 5.0, 30.0, 5.0, 12.0, 40.0, 0, 12000)
    timing = [window, dataclasses.replace(window, start_s=60.0, age_p99_ms=40.0)]
    recorder = {'lost_sequence_gaps': 0, 'write_errors': 0, 'dropped_before_clock': 0}
    return soak.Figures(topics, recorder, [], memory, timing, [4.0, 4.02],
                        info={'active_commands': 11000})


def test_verdict_passes_good_figures() -> None:
    assert soak.verdict(good_figures(), soak.Limits()) == []


@pytest.mark.parametrize('field, value', [('recorded', 11997), ('seq_gaps', 2),
                                          ('stamp_holes', 1), ('recorded', 12001)])
def test_verdict_fails_on_any_lost_message(field: str, value: int) -> None:
    fig = good_figures()
    setattr(fig.topics[2], field, value)
    bad = soak.verdict(fig, soak.Limits())
    assert len(bad) == 1 and bad[0].startswith('actuator/state:'), bad


def test_verdict_fails_on_recorder_counters_and_bag_problems() -> None:
    fig = good_figures()
    fig.recorder['lost_sequence_gaps'] = 1
    fig.bag_problems.append('bag damage: truncated')
    bad = soak.verdict(fig, soak.Limits())
    assert any('lost_sequence_gaps = 1' in b for b in bad) and 'bag damage: truncated' in bad


def test_verdict_fails_on_memory_growth() -> None:
    fig = good_figures()
    fig.memory['mcap_recorder'] = soak.MemTrend(70000.0, 90000.0, 2000.0, 100)
    bad = soak.verdict(fig, soak.Limits())
    assert len(bad) == 1 and 'mcap_recorder: RSS grows 2000 kB/min' in bad[0]
    # The quick run's looser limit lets that pass, not a gross leak.
    assert soak.verdict(fig, soak.QUICK_LIMITS) == []
    fig.memory['mcap_recorder'] = soak.MemTrend(70000.0, 90000.0, 9000.0, 20)
    assert soak.verdict(fig, soak.QUICK_LIMITS)


def test_verdict_fails_on_timing_drift_and_overruns() -> None:
    fig = good_figures()
    fig.timing[-1].age_median_ms = 12.0                    # > 2 x 5 + 1
    assert any('median estimate age drifted' in b for b in soak.verdict(fig, soak.Limits()))
    fig = good_figures()
    fig.timing[-1].interval_p99_ms = 30.0                  # > 2 x 12 + 5
    assert any('p99 command interval drifted' in b for b in soak.verdict(fig, soak.Limits()))
    fig = good_figures()
    fig.timing[-1].overruns = 200                          # > 0 + 1 % of 12000
    assert any('rig overruns' in b for b in soak.verdict(fig, soak.Limits()))


def test_quick_limits_note_the_drift_and_judge_the_rest(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """The quick run: a drift that FAILs the full run is a note only; a loss, a sequence gap,
    the recorder's counters, a gross leak and an open loop still FAIL it."""
    fig = good_figures()
    fig.timing[-1].age_median_ms = 40.0                    # > 2 x 5 + 5
    fig.timing[-1].interval_p99_ms = 90.0                  # > 3 x 12 + 20
    fig.timing[-1].overruns = 500
    assert len(soak.timing_drift(fig, soak.QUICK_LIMITS)) == 3
    assert len(soak.verdict(fig, soak.Limits())) == 3
    assert soak.verdict(fig, soak.QUICK_LIMITS) == []
    monkeypatch.setattr(soak, 'run', lambda args, work: fig)
    assert soak.main(['--quick']) == 0
    out = capsys.readouterr().out
    assert 'timing note: median estimate age drifted' in out and 'verdict: PASS' in out
    for spoil in (lambda f: setattr(f.topics[1], 'recorded', 11999),
                  lambda f: setattr(f.topics[3], 'seq_gaps', 1),
                  lambda f: f.recorder.__setitem__('write_errors', 1),
                  lambda f: f.memory.__setitem__('sim_rig',
                                                 soak.MemTrend(7e4, 9e4, 9000.0, 20)),
                  lambda f: f.info.__setitem__('active_commands', 0),
                  lambda f: setattr(f, 'drop_peaks_deg', []),
                  lambda f: setattr(f.timing[0], 'commands', 0)):
        bad_fig = dataclasses.replace(fig, topics=[dataclasses.replace(t) for t in fig.topics],
                                      recorder=dict(fig.recorder), memory=dict(fig.memory),
                                      timing=[dataclasses.replace(w) for w in fig.timing],
                                      info=dict(fig.info))
        spoil(bad_fig)
        assert len(soak.verdict(bad_fig, soak.QUICK_LIMITS)) == 1


def test_verdict_fails_when_the_loop_is_not_closed() -> None:
    fig = good_figures()
    fig.info['active_commands'] = 0
    assert any('no active command' in b for b in soak.verdict(fig, soak.Limits()))
    fig = good_figures()
    fig.drop_peaks_deg = []
    assert 'no drop test seen in sim/truth' in soak.verdict(fig, soak.Limits())


def test_main_exits_1_on_fail(monkeypatch: pytest.MonkeyPatch,
                              capsys: pytest.CaptureFixture[str]) -> None:
    fig = good_figures()
    fig.topics[0].recorded -= 1
    monkeypatch.setattr(soak, 'run', lambda args, work: fig)
    assert soak.main(['--quick']) == 1
    assert 'verdict: FAIL: lvdt/left/raw: 1 lost of 12000' in capsys.readouterr().out
    monkeypatch.setattr(soak, 'run', lambda args, work: good_figures())
    assert soak.main(['--quick']) == 0


def test_sim_time_run_clock_fails_only_when_rig_time_stands_still(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """--sim-time waits on rig time: a slow rig is no FAIL, a rig that (nearly) stops is."""
    wall = [1000.0]
    monkeypatch.setattr(soak.time, 'monotonic', lambda: wall[0])
    probe = SimpleNamespace(rig_ns=5 * 10 ** 9, value=lambda name, key: '3',
                            drain=lambda: None)
    clock = soak.RunClock(probe, True, stall_s=60.0)
    clock.start()
    for _ in range(600):                  # ten minutes at a tenth of real time: no FAIL
        wall[0] += 1.0
        probe.rig_ns += 100_000_000
        clock.check()
    assert clock.now() == pytest.approx(60.0)
    with pytest.raises(RuntimeError, match='rig time stood still'):
        for _ in range(40):               # lockstep misses only: 5 ms every 2 s
            wall[0] += 2.0
            probe.rig_ns += 5_000_000
            clock.check()
    real = soak.RunClock(probe, False, stall_s=60.0)
    real.start()
    wall[0] += 1000.0
    real.check()                          # real time: the wall clock, never a stall
    assert real.now() == pytest.approx(1000.0)


# --- the counting on fabricated bag contents -------------------------------------------------

PERIOD = 5_000_000


def rig_diag(stamp: int, published: int, overruns: int = 0) -> dict[str, int]:
    return {'stamp': stamp, 'published': published, 'overruns': overruns}


def test_rig_counting_finds_a_lost_sample_and_excuses_skipped_ones() -> None:
    t0 = 10 * 10 ** 9
    stamps = t0 + PERIOD * np.arange(1, 101)              # samples 1..100 after diag_a
    seqs = np.arange(1, 101)
    a, b = rig_diag(t0, 50), rig_diag(int(stamps[-1]), 150)
    ok = soak.count_rig_topic('sim/truth', stamps, seqs, a, b, PERIOD)
    assert (ok.expected, ok.recorded, ok.lost, ok.seq_gaps, ok.stamp_holes) == \
        (100, 100, 0, 0, 0)
    keep = np.ones(100, dtype=bool)
    keep[40] = False                                        # the recorder missed one
    lost = soak.count_rig_topic('sim/truth', stamps[keep], seqs[keep], a, b, PERIOD)
    assert (lost.lost, lost.seq_gaps, lost.stamp_holes) == (1, 1, 1)
    # The rig skipped 3 samples (an overrun): not published, so not lost.
    skipped = np.concatenate((stamps[:40], stamps[43:]))
    b3 = rig_diag(int(stamps[-1]), 147, overruns=3)
    fine = soak.count_rig_topic('sim/truth', skipped, np.arange(1, 98), a, b3, PERIOD)
    assert (fine.lost, fine.seq_gaps, fine.stamp_holes) == (0, 0, 0)
    # Messages outside the window do not count.
    extra = np.concatenate(([t0 - PERIOD], stamps, [int(stamps[-1]) + PERIOD]))
    out = soak.count_rig_topic('sim/truth', extra, np.arange(0, 102), a, b, PERIOD)
    assert (out.recorded, out.lost) == (100, 0)


def test_holes_before_and_after_the_window_are_told_apart() -> None:
    t0 = 10 * 10 ** 9
    stamps = t0 + PERIOD * np.arange(-20, 121)              # 20 before, 100 in, 20 after
    seqs = np.arange(1, 142)
    a, b = rig_diag(t0, 50), rig_diag(t0 + 100 * PERIOD, 150)
    keep = np.ones(stamps.size, dtype=bool)
    keep[[3, 4, 5]] = False                                 # the start-up lost three
    keep[20] = False                                        # the last one before the window
    keep[130] = False                                       # one after it
    c = soak.count_rig_topic('lvdt/left/raw', stamps[keep], seqs[keep], a, b, PERIOD)
    assert (c.lost, c.seq_gaps, c.stamp_holes, c.gaps_before, c.gaps_after) == \
        (0, 0, 0, 4, 1)
    keep[60] = False                                        # and one in the window
    c = soak.count_rig_topic('lvdt/left/raw', stamps[keep], seqs[keep], a, b, PERIOD)
    assert (c.lost, c.seq_gaps, c.gaps_before, c.gaps_after) == (1, 1, 4, 1)
    assert soak.gaps_outside(np.array([5, 5, 7, 9]), np.array([False, False, True, False]),
                             np.array([False, False, False, True])) == (1, 1)
    assert soak.gaps_outside(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool),
                             np.zeros(0, dtype=bool)) == (0, 0)


def test_publish_time_counting_and_sequence_gaps() -> None:
    pub = np.arange(1000, 2000, 10)                         # 100 messages
    seqs = np.arange(1, 101)
    a = {'publish': 1000, 'samples_published': 7}           # the first message is before it
    b = {'publish': 1990, 'samples_published': 106}
    ok = soak.count_by_publish_time('t', 'x', pub, seqs, a, b, 'samples_published')
    assert (ok.expected, ok.recorded, ok.lost, ok.seq_gaps) == (99, 99, 0, 0)
    keep = np.arange(100) != 50
    bad = soak.count_by_publish_time('t', 'x', pub[keep], seqs[keep], a, b,
                                     'samples_published')
    assert (bad.lost, bad.seq_gaps) == (1, 1)
    assert soak.seq_gaps(np.array([3, 4, 7, 8, 8])) == 2


def test_memory_slope_and_timing_windows() -> None:
    t = np.arange(0.0, 600.0, 5.0)
    rss = 70000.0 + 100.0 * t / 60.0 + np.where(np.arange(t.size) % 2, 30.0, -30.0)
    assert soak.slope_kb_min(t, rss) == pytest.approx(100.0, abs=2.0)
    assert np.isnan(soak.slope_kb_min(t[:2], rss[:2]))
    # Commands every 5 ms, 2 ms after their estimate; in the second window 4 ms after.
    est_stamp = np.arange(0, 20 * 10 ** 9, PERIOD, dtype=np.int64)
    cmd_stamp = est_stamp + np.where(est_stamp >= 10 * 10 ** 9, 4_000_000, 2_000_000)
    windows = soak.timing_windows(cmd_stamp, cmd_stamp, est_stamp, est_stamp + 1000,
                                  0, 20 * 10 ** 9, 10.0, [(0, 0), (15 * 10 ** 9, 7)], 200.0)
    assert [w.commands for w in windows] == [2000, 2000]
    assert windows[0].age_median_ms == pytest.approx(2.0)
    assert windows[1].age_p99_ms == pytest.approx(4.0)
    assert windows[0].interval_median_ms == pytest.approx(5.0)
    assert [w.overruns for w in windows] == [0, 7]


def test_drop_peaks_and_header_stamps() -> None:
    stamps = np.arange(1000) * PERIOD
    flag = np.zeros(1000)
    flag[100:400] = 1.0
    flag[600:] = 1.0
    roll = np.zeros(1000)
    roll[200] = np.radians(4.0)
    roll[700] = -np.radians(3.5)
    assert soak.drop_peaks(stamps, roll, flag) == pytest.approx([4.0, 3.5])
    cdr = bytes([0, 1, 0, 0]) + (12).to_bytes(4, 'little') + (345).to_bytes(4, 'little')
    assert soak.header_stamp_ns(cdr + b'\0' * 8) == 12 * 10 ** 9 + 345
