"""Subscriptions that the executor never wakes for: their owner takes what is queued when it
needs the newest value, so a flood on that topic costs the node a bounded amount of work.

An ordinary subscription hands every message to the executor, which deserialises it and runs
the callback, about 40 us of Python each: 20 000 messages a second on one topic take a whole
core, and every other callback of the node waits behind them. For an input whose newest value
is all that matters (the command in force, the piston position) the node need not hear each
message as it comes: it can take the queue when it is about to use the value. A
:class:`PolledSubscription` is such an input. It is a real subscription (the graph, matched
publisher counts and ``ros2 topic info`` see it), created on the node's handle but not handed
to the executor; :meth:`PolledSubscription.drain` takes at most the queue's depth of messages,
oldest first, and passes each to the callback. A flood then costs at most ``depth`` messages
per drain, whatever its rate; what it pushes out of the queue is lost, as it would be from an
ordinary subscription that cannot keep up.
"""
from __future__ import annotations

from typing import Any, Callable

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile
from rclpy.type_support import check_is_valid_msg_type


class PolledSubscription:
    """A subscription on ``node`` that :meth:`drain` reads; the executor never takes it."""

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: QoSProfile,
                 callback: Callable[[Any], None]) -> None:
        if qos.history != HistoryPolicy.KEEP_LAST or qos.depth < 1:
            raise ValueError('a polled subscription needs a KEEP_LAST queue of depth >= 1')
        check_is_valid_msg_type(msg_type)        # imports the type support
        with node.handle:
            # rcl expands and remaps the name, as for the node's own subscriptions.
            self._handle = _rclpy.Subscription(node.handle, msg_type, topic,
                                               qos.get_c_qos_profile())
        self.msg_type = msg_type
        self.topic = topic
        self.depth = qos.depth
        self._callback = callback
        self.taken = 0            #: messages taken since the start
        self.full_drains = 0      #: drains that stopped at the depth (a flood, or a stall)
        self._destroyed = False

    def drain(self) -> int:
        """Take what is queued, at most ``depth`` messages, oldest first; pass each to the
        callback. Returns how many were taken (0 once destroyed)."""
        return self._take(False, self._callback)

    def drain_raw(self, on_message: Callable[[bytes, dict[str, int]], None]) -> int:
        """As :meth:`drain`, but each message serialized (its CDR bytes as taken from the
        wire), with its MessageInfo, passed to ``on_message``; not to the callback."""
        return self._take(True, on_message)

    def _take(self, raw: bool, deliver: Callable[..., None]) -> int:
        n = 0
        while n < self.depth and not self._destroyed:
            with self._handle:
                taken = self._handle.take_message(self.msg_type, raw)
            if taken is None:
                return n
            n += 1
            self.taken += 1
            if raw:
                deliver(taken[0], taken[1])
            else:
                deliver(taken[0])
        if n == self.depth:
            self.full_drains += 1
        return n

    def destroy(self) -> None:
        """Release the subscription (before its node is destroyed); drains take nothing."""
        if not self._destroyed:
            self._destroyed = True
            self._handle.destroy_when_not_in_use()


class PolledInputs:
    """A node's polled subscriptions, drained together before the node uses their values."""

    def __init__(self, node: Node) -> None:
        self._node = node
        self.subscriptions: list[PolledSubscription] = []

    def add(self, msg_type: Any, topic: str, qos: QoSProfile,
            callback: Callable[[Any], None]) -> PolledSubscription:
        """A new polled subscription on the node, drained with the others."""
        sub = PolledSubscription(self._node, msg_type, topic, qos, callback)
        self.subscriptions.append(sub)
        return sub

    def drain(self) -> None:
        """Drain each subscription (at most its depth), in the order they were added."""
        for sub in self.subscriptions:
            sub.drain()

    def destroy(self) -> None:
        """Destroy each subscription (before the node is destroyed)."""
        for sub in self.subscriptions:
            sub.destroy()
