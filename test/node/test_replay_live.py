"""The passive reference bag played into live lvdt_left, lvdt_right and roll_estimator.

bag_player plays ``lvdt/left/raw``, ``lvdt/right/raw`` and ``actuator/state`` with ``/clock``
(not the recorded ``roll/estimate``) into the three nodes, each its own process with
use_sim_time; the probe listens to the live ``roll/estimate`` and compares it, matched by
stamp, with the estimate recorded in the bag. The live filter starts fresh at the first
sample played (the recorded one had run before the recording started), so valid estimates
from 1 s after the first live one are compared. The first 6 s of the bag (the drop at
about 2.6 s) are played at x0.25 (``RATE``): at x1 the best-effort sensor topics (lvdt/*/raw,
lvdt/*/displacement) lost a third of the samples on a loaded 2-core machine. Measured at x0.5:
944 to 968 of about 980 recorded valid estimates had a live one at the same stamp, RMS 4e-06
to 8e-06 rad, max 1.1e-04 rad (a lost sample changes the filter's path until it converges
back; with nothing lost the offline replay agrees exactly). A fresh-clone serial suite
(stop 26) lost 6 % at x0.5 and missed the RMS bound (893 of 948 matched, RMS 1.3e-4 rad,
max 3.1e-3 rad): the replay now runs at x0.25, half the rate for starved processes to keep
up with. Tolerances, with margin for a busier
machine: half the stamps matched, RMS < 1e-4 rad, max < 1e-3 rad (0.06 deg, against a
4.56 deg peak).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from his_control.recording.bag_reader import read_bag  # noqa: E402
from his_control.resources import config_path  # noqa: E402
from his_control.orchestration.graph import Graph  # noqa: E402
from his_control.ros.msgs import stamp_to_ns  # noqa: E402
from his_control.core.units import NS  # noqa: E402

STEP = Path(__file__).resolve().parents[2] / 'bags' / 'reference' / 'passive_step'
#: The replay's speed (see the module).
RATE = 0.25


def test_live_estimate_reproduces_the_recorded_one(
        ros_context: Any, executor: Any, tmp_path: Path) -> None:
    bag = read_bag(STEP, ['roll/estimate', 'lvdt/left/raw'])
    played_end = bag.on('lvdt/left/raw')[0].log_time_ns + 6 * NS
    recorded: dict[int, float] = {}
    for m in bag.on('roll/estimate'):
        msg = bag.decode(m)
        if msg.position[1] > 0.5:
            recorded[stamp_to_ns(msg.header.stamp)] = float(msg.position[0])
    last = max(t for t in recorded if t <= played_end)
    probe = rclpy.create_node('probe', context=ros_context, parameter_overrides=[
        Parameter('use_sim_time', value=True)])
    executor.add_node(probe)
    live: dict[int, float] = {}

    def on_estimate(msg: JointState) -> None:
        if msg.position[1] > 0.5:
            live[stamp_to_ns(msg.header.stamp)] = float(msg.position[0])

    probe.create_subscription(JointState, 'roll/estimate', on_estimate,
                              QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE))
    common = {'use_sim_time': True}
    with Graph(ros_context.get_domain_id(), tmp_path / 'logs') as graph:
        for side in ('left', 'right'):
            graph.start('lvdt_driver', name=f'lvdt_{side}',
                        params_files=[config_path('lvdt_driver.yaml')],
                        params={**common, 'side': side})
        graph.start('roll_estimator', params_files=[config_path('roll_estimator.yaml')],
                    params=common)
        # The estimator and both drivers are up (the player itself waits for its own
        # subscribers, the drivers, not for the drivers' displacements to be heard).
        topics = ('roll/estimate', 'lvdt/left/displacement', 'lvdt/right/displacement')
        assert spin_until(executor, lambda: all(probe.count_publishers(t) > 0 for t in topics),
                          30.0), {t: probe.count_publishers(t) for t in topics}
        player = graph.start('bag_player', params={
            'bag': str(STEP), 'rate': RATE, 'duration_s': 6.0,
            'topics': 'lvdt/left/raw,lvdt/right/raw,actuator/state',
            'delay_s': 1.0, 'wait_for_subscribers': 1})
        assert spin_until(executor, lambda: not player.alive(), 6.0 / RATE + 30.0), \
            'replay never ended'
        assert player.popen.returncode == 0, player.log_tail()
        # The last estimates in flight: until the live one reaches the end of what was
        # played (bounded: a lost last sample is judged by the counts below).
        spin_until(executor, lambda: bool(live) and max(live) >= last - NS // 20, 5.0)
        for proc in graph.nodes[:3]:
            assert proc.alive(), proc.log_tail()
    assert live, 'no valid live estimate'
    start = min(live) + NS
    both = sorted(t for t in live if t in recorded and t >= start)
    later = [t for t in recorded if start <= t <= max(live)]
    diff = np.array([live[t] - recorded[t] for t in both])
    print(f'live vs recorded: {len(both)} of {len(later)} matched, RMS '
          f'{np.sqrt(np.mean(diff ** 2)):.3g} rad, max {np.max(np.abs(diff)):.3g} rad')
    assert len(both) > 0.5 * len(later)
    assert np.sqrt(np.mean(diff ** 2)) < 1e-4 and np.max(np.abs(diff)) < 1e-3
