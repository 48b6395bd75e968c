"""bag_player with real rclpy: a reference bag replayed with its timing, /clock and a remap."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from his_control.analysis.drop_report import analyse  # noqa: E402
from his_control.core.errors import ConfigError  # noqa: E402
from his_control.recording.bag_reader import read_bag  # noqa: E402
from his_control.ros.bag_player import BagPlayerNode  # noqa: E402
from his_control.orchestration.graph import Graph  # noqa: E402
from his_control.ros.msgs import CLOCK_QOS, STATE_QOS, stamp_to_ns  # noqa: E402

STEP = Path(__file__).resolve().parents[2] / 'bags' / 'reference' / 'passive_step'
RATE = 2.5
DURATION = 3.0


def player(ctx: Any, **params: Any) -> BagPlayerNode:
    return BagPlayerNode(context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()])


def test_replays_with_timing_clock_and_remap(ros_context: Any, executor: Any,
                                             tmp_path: Path) -> None:
    """The console script as its own process: 3 s of bag around the drop at x2.5."""
    bag = read_bag(STEP)
    first = bag.messages[0].log_time_ns
    drop = analyse(bag).drop_ns
    offset_s = max(0.0, (drop - first) / 1e9 - 0.5)
    start_ns = first + int(offset_s * 1e9)
    expected = [m for m in bag.on('sim/truth')
                if start_ns <= m.log_time_ns <= start_ns + int(DURATION * 1e9)]
    probe = rclpy.create_node('probe', context=ros_context, parameter_overrides=[
        Parameter('use_sim_time', value=True)])
    executor.add_node(probe)
    got: list[tuple[int, JointState]] = []
    original: list[JointState] = []
    clocks: list[int] = []
    deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    probe.create_subscription(JointState, 'replay/truth',
                              lambda m: got.append((time.monotonic_ns(), m)), deep)
    probe.create_subscription(JointState, 'sim/truth', original.append, STATE_QOS)
    # A deep queue (the player's QoS otherwise): a stalled executor must not drop ticks the
    # count below relies on.
    probe.create_subscription(Clock, '/clock', lambda m: clocks.append(stamp_to_ns(m.clock)),
                              QoSProfile(depth=1000, reliability=CLOCK_QOS.reliability,
                                         durability=CLOCK_QOS.durability))
    with Graph(ros_context.get_domain_id(), tmp_path / 'logs') as graph:
        proc = graph.start('bag_player', params={
            'bag': str(STEP), 'rate': RATE, 'start_offset_s': offset_s,
            'duration_s': DURATION, 'topics': 'sim/truth',
            'remap': 'sim/truth:=replay/truth', 'delay_s': 0.2,
            'wait_for_subscribers': 1})
        assert spin_until(executor, lambda: not proc.alive(), 20.0), 'the replay never ended'
        assert proc.popen.returncode == 0, proc.log_tail()
    assert spin_until(executor, lambda: len(got) >= len(expected), 2.0), \
        f'{len(got)} of {len(expected)} messages'
    assert len(got) == len(expected) and not original
    # The same messages, in order.
    rolls = [float(m.position[0]) for _, m in got]
    assert rolls == [float(bag.decode(m).position[0]) for m in expected]
    # Timing: arrival times follow the recorded log times at RATE. Tolerances allow for a
    # loaded 2-core machine (a process descheduled for 100 ms); a wrong rate or a burst would
    # be off by a second or more. Measured against the median offset, not against the first
    # sample alone (one late first arrival would shift every error).
    arrival = (np.array([t for t, _ in got]) - got[0][0]) / 1e9
    recorded = (np.array([m.log_time_ns for m in expected]) - expected[0].log_time_ns) / 1e9
    offset = arrival - recorded / RATE
    error = np.abs(offset - np.median(offset))
    assert np.median(error) < 0.02 and np.percentile(error, 95) < 0.08 and \
        np.max(error) < 0.25, (f'timing error median {np.median(error):.4f} s, p95 '
                               f'{np.percentile(error, 95):.4f} s, max {np.max(error):.4f} s')
    # The rate itself: the slope of arrival against recorded time (a fit, robust to one late
    # sample at either end).
    assert np.polyfit(recorded, arrival, 1)[0] == pytest.approx(1.0 / RATE, rel=0.05)
    # /clock: the bag's time, never backwards, up to the last message; sim-time nodes follow.
    end = expected[-1].log_time_ns
    assert spin_until(executor, lambda: bool(clocks) and clocks[-1] == end and
                      probe.get_clock().now().nanoseconds == end, 2.0)
    assert len(clocks) > 0.5 * 100.0 * recorded[-1] / RATE
    assert all(b >= a for a, b in zip(clocks, clocks[1:]))
    assert min(clocks) >= expected[0].log_time_ns - 1e9 / 100.0 * RATE


def test_refuses_a_bag_with_nothing_to_play(ros_context: Any) -> None:
    with pytest.raises(ConfigError, match='no messages'):
        player(ros_context, bag=str(STEP), topics='not/in/the/bag')
    with pytest.raises(ConfigError, match='bag'):
        player(ros_context)


def test_loops_until_stopped(ros_context: Any, executor: Any) -> None:
    bag = read_bag(STEP)
    span_s = (bag.messages[-1].log_time_ns - bag.messages[0].log_time_ns) / 1e9
    tail = [m for m in bag.on('sim/truth')
            if m.log_time_ns - bag.messages[0].log_time_ns >= (span_s - 0.5) * 1e9]
    probe = rclpy.create_node('probe', context=ros_context)
    executor.add_node(probe)
    got: list[JointState] = []
    probe.create_subscription(JointState, 'sim/truth', got.append,
                              QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    node = player(ros_context, bag=str(STEP), rate=5.0, start_offset_s=span_s - 0.5,
                  topics='sim/truth', loop=True, publish_clock=False, delay_s=0.5)
    executor.add_node(node)
    assert spin_until(executor, lambda: node.loops >= 3, 10.0)
    node.stop()
    # stop() ends the replay thread: done is set and no further loop is played.
    assert node.done.wait(2.0)
    loops = node.loops
    assert spin_until(executor, lambda: len(got) >= 3 * len(tail), 2.0)
    first = float(got[0].position[0])
    assert [float(m.position[0]) for m in got[len(tail):2 * len(tail)]][0] == first
    assert node.loops == loops
