"""``live_view``: the live graph in Foxglove / Lichtblick (the Foxglove WebSocket protocol).

Topics are chosen by name (``topics``) or regular expression (``topic_regex``), less
``exclude_regex``, and looked for again every ``discovery_period_s``. Each is advertised as a
channel with its full ``ros2msg`` schema (the one the recorder writes into bags:
:func:`his_control.recording.schemas.full_schema`) and CDR message encoding. The node
subscribes to a topic only while a client is subscribed to its channel, serialized
(``raw=True``), and forwards the bytes as they came off the wire: nothing is decoded or
re-encoded. A throttle per topic (``max_rate_hz``, ``rate_limits``) drops messages first
thing, before any other work. The subscriptions are polled: the executor never wakes for a
message, a timer takes every subscribed topic's queue ``poll_rate_hz`` times a second.

The server (``his_control.recording.live_server``, the ``foxglove-sdk`` package) binds to
``host`` (127.0.0.1 by default) and ``port``. Clients may publish on ROS topics only with
``allow_client_publish`` and only on ``client_publish_topics``; read and set this node's
parameters only with ``allow_parameters``: otherwise the server does not advertise the
capability and refuses the request. With ``use_sim_time`` the server also tells clients the
sim time (``/clock``), so Foxglove's time follows the rig's.

``/diagnostics``: ``live_view: server`` (address, clients, topics served and subscribed,
messages forwarded and dropped by the throttle per topic, client messages published and
refused). It normally runs on the analysis PC; ``nice`` lowers its priority (main() only).
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import foxglove
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from his_control.core.errors import ConfigError, HisControlError
from his_control.recording.live_server import LiveServer, LiveServerError, ServerOptions
from his_control.recording.live_view import (LiveViewParams, Throttle, parse_rate_limits,
                                             selected)
from his_control.recording.schemas import SchemaError, canonical_type_name, full_schema
from his_control.resources import config_path
from his_control.ros.intake import PolledSubscription
from his_control.ros.mcap_recorder import subscription_qos
from his_control.ros.msgs import STATE_QOS, diag_status, message_class, ns_to_stamp
from his_control.ros.params import ParamBinding
from his_control.ros.runner import run_node

#: How soon the node follows what clients subscribe to (s).
SYNC_S = 0.1
#: The Foxglove layout shipped with the package (under its config folder).
LAYOUT = 'config/foxglove/his_control_layout.json'


@dataclass
class _Served:
    """One advertised topic: its type, throttle, counts and (while wanted) subscription."""

    type_name: str
    throttle: Throttle
    log: Callable[..., Any]
    subscription: PolledSubscription | None = None


class LiveViewNode(Node):
    """Advertises the chosen topics on a Foxglove WebSocket server and forwards their bytes."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('live_view', **kwargs)
        #: its status on /diagnostics, '<node>: <task>' as diagnostic_updater names them
        self.status_name = f'{self.get_name()}: server'
        self.binding = ParamBinding(self, LiveViewParams, on_change=self._on_change)
        p = self.binding.value
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._named, self._limits = self._resolve(p)
        self.topics: dict[str, _Served] = {}
        self._skipped: dict[str, str] = {}
        self._client_pubs: dict[str, Publisher] = {}
        self._client_published = 0
        self._client_refused: dict[str, int] = {}
        self._inbox_dropped = 0
        self._seen_version = -1
        # Parameter sets from a client (allow_parameters) come on an SDK thread: the changes
        # they make to the served topics are serialised with the executor's work.
        self._lock = threading.RLock()
        try:
            self.server = LiveServer(
                ServerOptions(host=p.host, port=p.port, name=p.server_name,
                              client_publish=p.allow_client_publish,
                              parameters=p.allow_parameters, time=self._sim_time,
                              backlog=p.message_backlog),
                get_params=self._get_params if p.allow_parameters else None,
                set_params=self._set_params if p.allow_parameters else None)
        except LiveServerError as exc:
            raise ConfigError(str(exc)) from None
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', STATE_QOS)
        self.create_timer(p.discovery_period_s, self._discover, clock=self._wall)
        # The SDK's threads only note what clients want; this follows it within SYNC_S.
        self.create_timer(SYNC_S, self._on_timer, clock=self._wall)
        # The subscriptions are polled (the executor never wakes for a message): one wake per
        # poll takes every topic's queue; only while a client is subscribed to something.
        self._poll = self.create_timer(1.0 / p.poll_rate_hz, self._drain, clock=self._wall)
        self._poll.cancel()
        self.create_timer(1.0, self._on_diagnostics, clock=self._wall)
        try:
            layout = str(config_path('foxglove/his_control_layout.json'))
        except HisControlError:
            layout = LAYOUT + ' (not installed)'
        self.get_logger().info(
            f'serving on ws://{p.host}:{self.server.port} (client publish '
            f'{"on" if p.allow_client_publish else "off"}, parameters '
            f'{"on" if p.allow_parameters else "off"}); the layout to import: {layout}')
        self._discover()

    # --- selection ------------------------------------------------------------------------
    def _resolve(self, p: LiveViewParams) -> tuple[set[str], dict[str, float]]:
        named = {self.resolve_topic_name(t) for t in p.topic_list}
        limits = {self.resolve_topic_name(t): hz
                  for t, hz in parse_rate_limits(p.rate_limits).items()}
        return named, limits

    def selected(self, topic: str) -> bool:
        """True if the full name ``topic`` is served (the selection in force)."""
        p = self.binding.value
        return selected(topic, self._named, p.topic_regex, p.exclude_regex)

    def _rate(self, topic: str) -> float:
        return self._limits.get(topic, self.binding.value.max_rate_hz)

    def _on_change(self, _old: LiveViewParams, new: LiveViewParams) -> None:
        # Applied at once: topics no longer selected go (their channels are closed), the
        # throttles take their new rates, new topics come with the next discovery.
        named, limits = self._resolve(new)
        with self._lock:
            self._named, self._limits = named, limits
            for topic in [t for t in self.topics
                          if not selected(t, named, new.topic_regex, new.exclude_regex)]:
                self._drop_topic(topic)
            for topic, state in self.topics.items():
                old = state.throttle
                state.throttle = Throttle(limits.get(topic, new.max_rate_hz))
                state.throttle.passed, state.throttle.dropped = old.passed, old.dropped

    def _discover(self) -> None:
        with self._lock:
            self._discover_locked()

    def _discover_locked(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.topics or topic in self._skipped or not self.selected(topic):
                continue
            if not self.get_publishers_info_by_topic(topic):
                continue              # only subscribers so far: nothing to show
            self._advertise(topic, types[0])
            if len(types) > 1:
                self.get_logger().warning(f'{topic} has several types {types}: serving '
                                          f'{types[0]} only')

    def _advertise(self, topic: str, type_name: str) -> None:
        try:
            name = canonical_type_name(type_name)
            self.server.add_topic(topic, name, full_schema(name))
        except (SchemaError, LiveServerError) as exc:
            self._skipped[topic] = str(exc)
            self.get_logger().warning(f'not serving {topic}: {exc}')
            return
        self.topics[topic] = _Served(name, Throttle(self._rate(topic)),
                                     self.server.logger(topic))
        self._seen_version = -1       # a client may be waiting for it already

    def _drop_topic(self, topic: str) -> None:
        state = self.topics.pop(topic)
        if state.subscription is not None:
            state.subscription.destroy()
        self.server.remove_topic(topic)
        self._seen_version = -1       # the next sync looks again (the poll timer)

    # --- following the clients ------------------------------------------------------------
    def _sync(self) -> None:
        """Act on what clients changed since the last time (nothing: return at once)."""
        version = self.server.version()
        if version == self._seen_version:
            return
        with self._lock:
            self._seen_version = version
            self._follow(self.server.wanted())

    def _follow(self, wanted: dict[str, int]) -> None:
        """Subscribe to what clients want, unsubscribe from what none wants; publish what
        clients sent."""
        for topic, state in self.topics.items():
            if topic in wanted and state.subscription is None:
                state.subscription = self._subscribe(topic, state)
            elif topic not in wanted and state.subscription is not None:
                state.subscription.destroy()
                state.subscription = None
        polling = any(s.subscription is not None for s in self.topics.values())
        if polling and self._poll.is_canceled():
            self._poll.reset()
        elif not polling and not self._poll.is_canceled():
            self._poll.cancel()
        if self.binding.value.allow_client_publish:
            self._publish_client_messages()

    def _subscribe(self, topic: str, state: _Served) -> PolledSubscription:
        offered = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
        qos = subscription_qos(offered, self.binding.value.qos_depth)
        if self.binding.value.best_effort and qos.durability != DurabilityPolicy.TRANSIENT_LOCAL:
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=qos.depth,
                             reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
        return PolledSubscription(self, message_class(state.type_name), topic, qos,
                                  lambda _msg: None)     # drained raw, never to it

    def _drain(self) -> None:
        """Forward what the subscribed topics queued since the last drain (the poll timer).

        Per message: the throttle first, on the publisher's source timestamp (a dropped
        message costs a comparison), then the bytes to the server as they came. The log time
        is the node's clock less the message's age (sim time under ``use_sim_time``), so the
        messages of one drain keep their spacing in the app's plots.
        """
        with self._lock:
            subscribed = [s for s in self.topics.values() if s.subscription is not None]
        if not subscribed:
            return
        wall = time.time_ns()
        offset = (self.get_clock().now().nanoseconds or wall) - wall
        for state in subscribed:
            admit, log = state.throttle.admit, state.log

            def on_message(data: bytes, info: dict[str, int]) -> None:
                sent = info.get('source_timestamp') or wall
                if admit(sent):
                    log(data, sent + offset)
            if state.subscription is not None:
                state.subscription.drain_raw(on_message)

    def _publish_client_messages(self) -> None:
        allowed = {self.resolve_topic_name(t) for t in self.binding.value.publish_list}
        messages, dropped = self.server.take_client_messages()
        self._inbox_dropped += dropped
        for msg in messages:
            topic = self.resolve_topic_name(msg.topic)
            if topic not in allowed or msg.encoding != 'cdr':
                why = 'not in client_publish_topics' if topic not in allowed else \
                    f'encoding {msg.encoding!r} (cdr only)'
                self._client_refused[topic] = self._client_refused.get(topic, 0) + 1
                self.get_logger().warning(f'client {msg.client_id}: not publishing on '
                                          f'{topic}: {why}', throttle_duration_sec=5.0)
                continue
            pub = self._client_pubs.get(topic)
            if pub is None:
                try:
                    pub = self.create_publisher(message_class(msg.schema_name), topic,
                                                STATE_QOS)
                except (HisControlError, SchemaError) as exc:
                    self._client_refused[topic] = self._client_refused.get(topic, 0) + 1
                    self.get_logger().warning(f'not publishing on {topic}: {exc}',
                                              throttle_duration_sec=5.0)
                    continue
                self._client_pubs[topic] = pub
            pub.publish(msg.data)      # the CDR bytes as the client sent them
            self._client_published += 1

    def _on_timer(self) -> None:
        self._sync()
        if self._sim_time:
            now = self.get_clock().now().nanoseconds
            if now:
                self.server.broadcast_time(now)   # Foxglove's time follows the rig's

    # --- parameters (allow_parameters only; called from an SDK thread) -------------------
    def _get_params(self, names: list[str]) -> list[foxglove.Parameter]:
        wanted = names or sorted(self._parameters)
        out = []
        for name in wanted:
            if self.has_parameter(name):
                value = self.get_parameter(name).value
                if isinstance(value, (bool, int, float, str)):
                    out.append(foxglove.Parameter(name, value=value))
        return out

    def _set_params(self, params: list[foxglove.Parameter]) -> list[foxglove.Parameter]:
        changes = []
        for item in params:
            value = item.get_value()
            if self.has_parameter(item.name) and isinstance(value, (bool, int, float, str)):
                changes.append(Parameter(item.name, value=value))
        for change, result in zip(changes, self.set_parameters(changes)):
            if not result.successful:
                self.get_logger().warning(f'client parameter {change.name} refused: '
                                          f'{result.reason}')
        return self._get_params([item.name for item in params])

    # --- status and closing ---------------------------------------------------------------
    def _on_diagnostics(self) -> None:
        p = self.binding.value
        wanted = self.server.wanted()
        with self._lock:
            served = sorted(self.topics.items())
        values: dict[str, object] = {
            'address': f'ws://{p.host}:{self.server.port}',
            'port': self.server.port,
            'clients_subscribed': self.server.clients(),
            'topics_served': len(served),
            'topics_subscribed': sum(1 for _, s in served if s.subscription is not None),
            'client_publish': 'on' if p.allow_client_publish else 'off',
            'parameters': 'on' if p.allow_parameters else 'off',
            'client_messages_published': self._client_published,
            'client_messages_refused': sum(self._client_refused.values()),
            'client_messages_dropped': self._inbox_dropped,
            'skipped_topics': ', '.join(sorted(self._skipped)) or 'none',
        }
        for topic, state in served:
            values[f'{topic} clients'] = wanted.get(topic, 0)
            values[f'{topic} forwarded'] = state.throttle.passed
            values[f'{topic} dropped by throttle'] = state.throttle.dropped
            if state.subscription is not None:
                values[f'{topic} full queues'] = state.subscription.full_drains
        level, message = DiagnosticStatus.OK, \
            f'serving {len(served)} topics, {self.server.clients()} clients'
        if self._skipped:
            level = DiagnosticStatus.WARN
            message += f'; {len(self._skipped)} topics without a schema'
        arr = DiagnosticArray()
        arr.header.stamp = ns_to_stamp(self.get_clock().now().nanoseconds)
        arr.status.append(diag_status(self.status_name, self.get_fully_qualified_name(),
                                      level, message, values))
        self.pub_diag.publish(arr)

    def destroy_node(self) -> None:
        """Stop the server (clients are disconnected), release the polled subscriptions, then
        destroy the node."""
        server = getattr(self, 'server', None)
        if server is not None:
            server.close()
        for state in getattr(self, 'topics', {}).values():
            if state.subscription is not None:
                state.subscription.destroy()
                state.subscription = None
        super().destroy_node()


def _build() -> LiveViewNode:
    node = LiveViewNode()
    if node.binding.value.nice:
        os.nice(node.binding.value.nice)
    return node


def main(args: list[str] | None = None) -> None:
    """Serve until Ctrl-C, SIGTERM or shutdown, on the single-threaded executor (the node's
    work is in its timers: the subscriptions are polled)."""
    run_node('live_view', _build, args, default_executor='single')
