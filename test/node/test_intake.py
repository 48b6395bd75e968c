"""PolledSubscription (his_control/ros/intake.py): a real subscription that the executor never
dispatches; a drain takes at most the queue's depth, oldest first, so a flood costs a bounded
intake."""
from __future__ import annotations

import pytest

pytest.importorskip('rclpy')

from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Int64  # noqa: E402

from his_control.ros.intake import PolledInputs, PolledSubscription  # noqa: E402

from conftest import spin_until  # noqa: E402

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                 reliability=ReliabilityPolicy.RELIABLE)
DEEP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                  reliability=ReliabilityPolicy.RELIABLE)


def test_the_executor_never_takes_it_and_a_drain_is_bounded(ros_context: object,
                                                            executor: object) -> None:
    import rclpy
    node = rclpy.create_node('intake_test', context=ros_context)
    executor.add_node(node)  # type: ignore[attr-defined]
    polled: list[int] = []
    heard: list[int] = []
    sub = PolledSubscription(node, Int64, 'flood', QOS, lambda m: polled.append(m.data))
    node.create_subscription(Int64, 'flood', lambda m: heard.append(m.data), DEEP)
    pub = node.create_publisher(Int64, 'flood', DEEP)
    # The graph sees the polled subscription like any other.
    assert spin_until(executor, lambda: pub.get_subscription_count() == 2, 30.0)
    for i in range(250):
        pub.publish(Int64(data=i))
    # The ordinary subscription has heard the last one, so the polled queue holds it too.
    assert spin_until(executor, lambda: heard[-1:] == [249], 30.0), heard[-5:]
    assert polled == [], 'the executor dispatched a polled subscription'

    taken = sub.drain()
    assert taken == len(polled) <= QOS.depth
    assert polled == sorted(polled) and polled[-1] == 249, polled   # oldest first, newest in
    assert sub.taken == taken and sub.full_drains == (1 if taken == QOS.depth else 0)
    assert sub.drain() == 0                                          # nothing is left

    pub.publish(Int64(data=1000))
    assert spin_until(executor, lambda: heard[-1:] == [1000], 30.0)
    assert sub.drain() == 1 and polled[-1] == 1000

    sub.destroy()
    assert spin_until(executor, lambda: pub.get_subscription_count() == 1, 30.0)
    pub.publish(Int64(data=2000))
    assert spin_until(executor, lambda: heard[-1:] == [2000], 30.0)
    assert sub.drain() == 0 and polled[-1] == 1000
    sub.destroy()                                                    # twice is harmless


def test_it_needs_a_bounded_queue(ros_context: object) -> None:
    import rclpy
    node = rclpy.create_node('intake_test_qos', context=ros_context)
    try:
        with pytest.raises(ValueError, match='KEEP_LAST'):
            PolledSubscription(node, Int64, 'x',
                               QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=10),
                               lambda m: None)
    finally:
        node.destroy_node()


def test_a_group_drains_and_destroys_each_of_its_inputs(ros_context: object,
                                                        executor: object) -> None:
    import rclpy
    node = rclpy.create_node('intake_group_test', context=ros_context)
    executor.add_node(node)  # type: ignore[attr-defined]
    got: list[tuple[str, int]] = []
    heard: list[tuple[str, int]] = []
    inputs = PolledInputs(node)
    pubs = {}
    for topic in ('a', 'b'):
        inputs.add(Int64, topic, QOS, lambda m, topic=topic: got.append((topic, m.data)))
        node.create_subscription(Int64, topic, lambda m, topic=topic: heard.append(
            (topic, m.data)), DEEP)
        pubs[topic] = node.create_publisher(Int64, topic, DEEP)
    assert spin_until(executor, lambda: all(p.get_subscription_count() == 2
                                            for p in pubs.values()), 30.0)
    pubs['a'].publish(Int64(data=1))
    pubs['b'].publish(Int64(data=2))
    assert spin_until(executor, lambda: len(heard) == 2, 30.0)
    assert got == []
    inputs.drain()
    assert got == [('a', 1), ('b', 2)]                      # in the order they were added
    inputs.destroy()
    assert spin_until(executor, lambda: all(p.get_subscription_count() == 1
                                            for p in pubs.values()), 30.0)
