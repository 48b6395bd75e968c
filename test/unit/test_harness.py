"""The harness's rig clock: what counts as the rig's time standing still, and waits that end
on rig time; on a fake probe and a fake wall clock (no ROS graph, no waiting)."""
from __future__ import annotations

from typing import Any

import pytest

pytest.importorskip('rclpy')

from his_control.core.units import NS  # noqa: E402
from his_control.orchestration import harness  # noqa: E402
from his_control.orchestration.harness import RigClock  # noqa: E402
from his_control.orchestration.operator import StageError  # noqa: E402


class FakeWall:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class FakeProbe:
    """Spinning advances the fake wall clock by 10 ms and the rig by ``rig_step_ns``."""

    def __init__(self, wall: FakeWall, rig_step_ns: int) -> None:
        self.wall = wall
        self.rig_ns = 0
        self.rig_step_ns = rig_step_ns
        self.alive_checks = 0
        self.executor = self
        self.graph = self

    def spin_once(self, timeout_sec: float = 0.0) -> None:
        self.wall.t += 0.01
        self.rig_ns += self.rig_step_ns

    def drain(self, max_s: float = 2.0) -> None:
        pass

    def check_alive(self) -> None:
        self.alive_checks += 1


@pytest.fixture
def wall(monkeypatch: pytest.MonkeyPatch) -> FakeWall:
    fake = FakeWall()
    monkeypatch.setattr(harness.time, 'monotonic', fake)
    return fake


def clock(probe: Any, stall_s: float = 5.0, min_progress_s: float = 0.0) -> RigClock:
    return RigClock(probe, lambda: probe.rig_ns, stall_s, min_progress_s)


def test_any_advance_is_progress_by_default(wall: FakeWall) -> None:
    p = FakeProbe(wall, 0)
    c = clock(p)
    c.start()
    wall.t += 4.9
    assert c.stalled() is None
    p.rig_ns += 1                       # one nanosecond of rig time: progress (seen now)
    assert c.stalled() is None
    wall.t += 4.9
    assert c.stalled() is None
    wall.t += 0.2                       # 5.1 s since that progress, nothing new
    assert 'stood still' in (c.stalled() or '')
    with pytest.raises(StageError, match='stood still'):
        c.check()


def test_min_progress_counts_a_slow_trickle_as_a_stall(wall: FakeWall) -> None:
    p = FakeProbe(wall, 0)
    c = clock(p, stall_s=60.0, min_progress_s=1.0)
    c.start()
    for _ in range(30):                 # 2.5 ms of rig time every 2 s: a lock step timing out
        wall.t += 2.0
        p.rig_ns += int(2.5e6)
        assert c.stalled() is None
    wall.t += 2.0
    p.rig_ns += int(2.5e6)
    assert c.stalled() is not None      # 62 s of wall time, 77.5 ms of rig time
    p.rig_ns += NS                      # a whole second: progress again
    assert c.stalled() is None


def test_wait_times_out_in_rig_time_not_wall_time(wall: FakeWall) -> None:
    p = FakeProbe(wall, int(0.001 * NS))    # the rig at a tenth of real time
    c = clock(p, stall_s=5.0)
    p.rig_ns = 1
    t_wall = wall.t
    assert not c.wait(lambda: False, 2.0)   # 2 s of rig time ...
    assert wall.t - t_wall == pytest.approx(20.0, rel=0.01)    # ... took 20 s of wall time
    assert p.alive_checks > 0


def test_wait_fails_early_when_the_rig_stands_still(wall: FakeWall) -> None:
    p = FakeProbe(wall, 0)
    p.rig_ns = 5 * NS
    c = clock(p, stall_s=3.0)
    t_wall = wall.t
    assert not c.wait(lambda: False, 1.0)
    assert wall.t - t_wall == pytest.approx(3.0, abs=0.05)     # the stall limit, in wall time


def test_wait_ends_on_the_predicate_and_until_names_what_it_waited_for(wall: FakeWall) -> None:
    p = FakeProbe(wall, int(0.005 * NS))
    c = clock(p)
    p.rig_ns = 1
    c.until('half a second of rig time', lambda: p.rig_ns > 0.5 * NS, 1.0)
    assert p.rig_ns == pytest.approx(0.5 * NS, abs=0.006 * NS)
    with pytest.raises(StageError, match='never true.*0.2 s of rig time'):
        c.until('never true', lambda: False, 0.2)


def test_rig_time_begins_with_the_first_sample(wall: FakeWall) -> None:
    p = FakeProbe(wall, 0)
    c = clock(p, stall_s=100.0)
    seen = []

    def first_sample_late() -> bool:
        seen.append(p.rig_ns)
        if len(seen) == 300:            # 3 s of wall time before the rig's first sample
            p.rig_step_ns = int(0.01 * NS)
            p.rig_ns = 7 * NS
        return False
    assert not c.wait(first_sample_late, 1.0)
    assert p.rig_ns - 7 * NS == pytest.approx(1.0 * NS, abs=0.02 * NS)
