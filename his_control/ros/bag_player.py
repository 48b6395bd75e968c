"""``bag_player``: publish a bag's messages again with their recorded timing.

Reads the bag with :func:`his_control.recording.bag_reader.read_bag` (damaged bags replay what
could be read, with a warning), publishes the serialized bytes as they were recorded
(``Publisher.publish`` takes ``bytes`` in Jazzy) on publishers of the recorded types and
offered QoS, at ``rate`` times the recorded speed, from ``start_offset_s`` for ``duration_s``,
(after ``delay_s`` and, if asked, once ``wait_for_subscribers`` have connected) optionally in
a loop, with ``topics``/``exclude_regex`` selection and ``remap`` renames. With
``publish_clock`` it publishes ``/clock`` with the bag's time at ``clock_rate_hz`` (wall) and
once at the end, so nodes with ``use_sim_time`` run on the recording's time; a recorded
``/clock`` is then not replayed. Timing runs on its own thread (steady clock); the node spins
for parameters and services. With ``exit_at_end`` the process ends after the last message.
"""
from __future__ import annotations

import re
import threading
import time
from typing import Any, Callable

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.type_support import check_is_valid_msg_type
from rosgraph_msgs.msg import Clock as ClockMsg

from his_control.core.units import NS
from his_control.core.errors import ConfigError
from his_control.recording.bag_reader import read_bag
from his_control.recording.params import PlayerParams, parse_remaps
from his_control.recording.playback import (PlayItem, bag_time_ns, offered_reliability_durability,
                                            plan, wall_target_ns)
from his_control.recording.schemas import SchemaError
from his_control.ros.msgs import CLOCK_QOS, message_class, ns_to_stamp
from his_control.ros.params import ParamBinding
from his_control.ros.runner import run_node

#: Longest wait for ``wait_for_subscribers`` before the replay starts anyway.
_SUBSCRIBER_WAIT_S = 30.0


_TYPE_NAME = re.compile(r'[A-Za-z][A-Za-z0-9_]*/(msg/)?[A-Za-z][A-Za-z0-9_]*')


def publishable_class(type_name: str) -> Any:
    """The installed ROS message class of a bag's ``type_name``; SchemaError (one line) when
    the name is malformed, the type is not installed, or it is no ROS 2 message."""
    if not _TYPE_NAME.fullmatch(type_name):
        raise SchemaError(f'message type {type_name!r} is not of the form pkg/msg/Type')
    cls = message_class(type_name)
    try:
        check_is_valid_msg_type(cls)
    except Exception as exc:  # noqa: BLE001 (rclpy raises several kinds here)
        raise SchemaError(f'{type_name} is not a ROS 2 message type: '
                          f'{" ".join(str(exc).split())[:120]}') from None
    return cls


class BagPlayerNode(Node):
    """Loads the bag, creates one publisher per replayed topic, and replays on a thread."""

    def __init__(self, on_end: Callable[[], None] | None = None, **kwargs: Any) -> None:
        """Load the bag and start the replay thread.

        ``on_end`` runs on the replay thread after the last message when ``exit_at_end`` is
        set (never when looping).
        """
        super().__init__('bag_player', **kwargs)
        self._on_end = on_end
        self.binding = ParamBinding(self, PlayerParams)
        p = self.binding.value
        if not p.bag:
            raise ConfigError('bag: name the bag folder or .mcap file to replay')
        bag = read_bag(p.bag)
        for damage in bag.damage:
            self.get_logger().warning(f'{damage} (replaying what could be read)')
        skip = ['/clock'] if p.publish_clock else []
        self.items: list[PlayItem] = plan(bag.messages, p.topic_list, p.exclude_regex,
                                          parse_remaps(p.remap), int(p.start_offset_s * NS),
                                          skip, int(p.duration_s * NS))
        if not self.items:
            raise ConfigError(f'{p.bag}: no messages to replay with this selection')
        self.publishers_by_topic: dict[str, Publisher] = {}
        missing: set[str] = set()
        for source, out in sorted({(i.source_topic, i.topic) for i in self.items}):
            info = bag.topics[source]
            try:
                cls = publishable_class(info.type_name)
            except SchemaError as exc:
                # A type not installed here cannot be published: replay the others.
                self.get_logger().warning(f'not replaying {source}: {exc}')
                missing.add(out)
                continue
            reliability, durability = offered_reliability_durability(info.offered_qos_profiles)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=p.qos_depth,
                reliability=ReliabilityPolicy.RELIABLE if reliability == 'reliable'
                else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if durability == 'transient_local'
                else DurabilityPolicy.VOLATILE)
            self.publishers_by_topic[out] = self.create_publisher(cls, out, qos)
        self.items = [i for i in self.items if i.topic not in missing]
        if not self.items:
            raise ConfigError(f'{p.bag}: none of the selected types can be published here')
        self.pub_clock = self.create_publisher(ClockMsg, '/clock', CLOCK_QOS) \
            if p.publish_clock else None
        self.published = 0
        self.loops = 0
        self.done = threading.Event()
        self._stop = threading.Event()
        span = (self.items[-1].log_time_ns - self.items[0].log_time_ns) / NS
        self.get_logger().info(f'replaying {len(self.items)} messages on '
                               f'{len(self.publishers_by_topic)} topics, {span:.2f} s of bag '
                               f'time at x{p.rate:g}{" in a loop" if p.loop else ""}')
        self._thread = threading.Thread(target=self._run, name='bag_player', daemon=True)
        self._thread.start()

    def _publish_clock(self, t_ns: int) -> None:
        if self.pub_clock is not None:
            self.pub_clock.publish(ClockMsg(clock=ns_to_stamp(t_ns)))

    def _run(self) -> None:
        p = self.binding.value
        if self._stop.wait(p.delay_s):
            return
        deadline = time.monotonic() + _SUBSCRIBER_WAIT_S
        while p.wait_for_subscribers and any(
                pub.get_subscription_count() < p.wait_for_subscribers
                for pub in self.publishers_by_topic.values()):
            if time.monotonic() > deadline:
                self.get_logger().warning(f'starting without {p.wait_for_subscribers} '
                                          'subscribers on every topic')
                break
            if self._stop.wait(0.02):
                return
        try:
            while not self._stop.is_set():
                if not self._play_once(p):
                    return
                self.loops += 1
                if not p.loop:
                    break
        except Exception as exc:  # noqa: BLE001 (a dying thread must say why, then stop)
            self.get_logger().error(f'replay stopped: {exc}')
        finally:
            self.done.set()
        if self._on_end is not None and p.exit_at_end and not self._stop.is_set():
            # Reliable subscribers may still be taking the last messages: wait for their
            # acknowledgements (bounded) so leaving does not drop them.
            for pub in self.publishers_by_topic.values():
                pub.wait_for_all_acked(Duration(seconds=1.0))
            self.get_logger().info(f'end of the bag: {self.published} messages published')
            self._on_end()

    def _play_once(self, p: PlayerParams) -> bool:
        """Publish every item once with its timing; False when stopped."""
        period_ns = int(NS / p.clock_rate_hz)
        b0 = self.items[0].log_time_ns
        w0 = time.monotonic_ns()
        next_clock = w0
        for item in self.items:
            target = wall_target_ns(item.log_time_ns, b0, w0, p.rate)
            while True:
                if self._stop.is_set():
                    return False
                now = time.monotonic_ns()
                if self.pub_clock is not None and next_clock <= now and next_clock < target:
                    # Never past the next message's time; missed ticks are skipped, not sent
                    # in a burst.
                    self._publish_clock(bag_time_ns(min(now, target), b0, w0, p.rate))
                    next_clock = max(next_clock + period_ns, now + period_ns // 2)
                    continue
                if now >= target:
                    break
                wake = min(target, next_clock) if self.pub_clock is not None else target
                self._stop.wait(max(0, wake - now) / NS)
            self.publishers_by_topic[item.topic].publish(item.data)
            self.published += 1
        # The clock ends where the bag does (ticks alone may stop up to a period short).
        self._publish_clock(self.items[-1].log_time_ns)
        return True

    def stop(self) -> None:
        """Stop the replay thread and wait for it."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)


def main(args: list[str] | None = None) -> None:
    """Replay until the end of the bag (with ``exit_at_end``), Ctrl-C, SIGTERM or shutdown."""
    def factory() -> BagPlayerNode:
        # At the end, shut the context down: run_node's spin returns and the process exits.
        return BagPlayerNode(on_end=lambda: rclpy.try_shutdown())

    run_node('bag_player', factory, args, default_executor='single')
