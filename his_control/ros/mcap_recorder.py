"""``mcap_recorder``: record topics, serialized, into a rosbag2-compatible MCAP bag.

Topics are chosen by name (``topics``, comma-separated), by regular expression
(``topic_regex``) or all of them (``all_topics``), less ``exclude_regex`` and hidden topics;
the graph is searched again every ``discovery_period_s``, so topics that appear later are
recorded from then on (a changed selection too; a changed ``description`` goes into the bag).
Each subscription takes serialized bytes (``raw=True``) with the QoS its publishers offer
(reliable only if all are, transient local only if all are). Log time is
the node's clock at reception (sim time with ``use_sim_time``), publish time the DDS source
timestamp. The bag holds the parameters of the running nodes (``ListParameters`` and
``GetParameters`` on each, best effort), the model files they name, this package's version and
``description``. ``/diagnostics`` reports counts, size and losses, the nodes whose parameters
the bag holds (``parameters_of``) and the newest log time written (``newest_log_time_ns``).

Losses: each message's publication sequence number is compared with the previous one of its
topic; a gap is a message the recorder never got (a queue overflow, a best-effort loss).
Counted only for topics that never had more than one publisher (sequence numbers are per
publisher and the message info does not say which publisher sent a message: on a topic such
as ``/diagnostics`` the numbers of several publishers interleave, and once one of them has
gone the next discovery sees one publisher again; so the most publishers ever seen counts,
and the graph is asked again before a gap is counted) and where the middleware reports them
(Fast DDS does). ``/diagnostics`` names the topics with gaps.

SIGINT and SIGTERM close the bag (footer, metadata.yaml): rclpy's SIGTERM handler shuts the
context down; SIGINT is noted and the next tick (0.1 s) shuts it down, so no KeyboardInterrupt
lands in the middle of a write; ``run_node`` then destroys the node and
:meth:`McapRecorderNode.destroy_node` closes the bag first. After SIGKILL the bag reads up
to its last written chunk (``chunk_interval_s`` bounds what is lost).
"""
from __future__ import annotations

import datetime
import json
import re
import signal
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.client import Client
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from rclpy.task import Future

from his_control import __version__
from his_control.core.units import NS
from his_control.core.errors import ConfigError, HisControlError
from his_control.core.params import to_flat
from his_control.recording.bag_writer import (BagContext, BagWriteError, BagWriter,
                                              WriterOptions)
from his_control.recording.params import RecorderParams, split_list
from his_control.recording.schemas import SchemaError, full_schema, type_hash
from his_control.resources import config_path
from his_control.ros.msgs import STATE_QOS, diag_status, message_class, ns_to_stamp
from his_control.ros.params import ParamBinding
from his_control.ros.runner import run_node


def _duration(ns: int) -> dict[str, int]:
    return {'sec': int(ns // NS), 'nsec': int(ns % NS)}


def qos_to_dict(qos: QoSProfile) -> dict[str, Any]:
    """An rclpy QoS profile in rosbag2's metadata-version-9 form (policy names, sec/nsec)."""
    return {
        'history': qos.history.name.lower(), 'depth': int(qos.depth),
        'reliability': qos.reliability.name.lower(),
        'durability': qos.durability.name.lower(),
        'deadline': _duration(qos.deadline.nanoseconds),
        'lifespan': _duration(qos.lifespan.nanoseconds),
        'liveliness': qos.liveliness.name.lower(),
        'liveliness_lease_duration': _duration(qos.liveliness_lease_duration.nanoseconds),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions)}


def subscription_qos(offered: list[QoSProfile], depth: int) -> QoSProfile:
    """A request compatible with every offer (rosbag2's ``adapt_request_to_offers``)."""
    reliable = bool(offered) and all(q.reliability == ReliabilityPolicy.RELIABLE
                                     for q in offered)
    latched = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                    for q in offered)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                      else DurabilityPolicy.VOLATILE)


@dataclass
class _TopicState:
    """Per recorded topic: counts and the first and last publication sequence numbers."""

    type_name: str
    publishers: int = 0
    max_publishers: int = 0   # the most ever seen: above 1, sequence gaps are not losses
    received: int = 0
    gaps: int = 0
    first_seq: int | None = None
    last_seq: int | None = None


@dataclass
class _ParamFetch:
    """Getting one node's parameters: list, then get, within a deadline (steady ns)."""

    name: str
    deadline_ns: int
    list_client: Client
    get_client: Client
    future: Future | None = None
    names: list[str] = field(default_factory=list)
    stage: str = 'wait'


class McapRecorderNode(Node):
    """Subscribes to the chosen topics (serialized) and hands the bytes to a BagWriter."""

    def __init__(self, quiet_sigint: bool = False, **kwargs: Any) -> None:
        """Build the recorder; ``quiet_sigint`` (main() only) handles SIGINT itself.

        With ``quiet_sigint`` SIGINT ends the recording at the next tick instead of raising
        KeyboardInterrupt in the middle of a write.
        """
        super().__init__('mcap_recorder', **kwargs)
        self._sigint = False
        if quiet_sigint:
            signal.signal(signal.SIGINT, self._on_sigint)
        self.binding = ParamBinding(self, RecorderParams, on_change=self._on_change)
        p = self.binding.value
        if not p.selects_something:
            raise ConfigError('nothing to record: set topics, topic_regex or all_topics')
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        utc = datetime.datetime.now(datetime.timezone.utc)
        self.output = Path(p.output or f'bags/{utc.strftime("%Y_%m_%d-%H_%M_%S")}')
        self._started_utc = utc.isoformat(timespec='seconds')
        self._description = p.description
        self._node_params: dict[str, dict[str, Any]] = {
            self.get_fully_qualified_name(): to_flat(p)}
        self._models: dict[str, str] = {}
        for name in split_list(p.model_files):
            self._add_model(name)
        options = WriterOptions(
            compression=p.compression, chunk_size_bytes=p.chunk_size_kib * 1024,
            chunk_interval_ns=int(p.chunk_interval_s * NS),
            max_file_size_bytes=int(p.max_file_size_mb * 1e6),
            max_file_duration_ns=int(p.max_file_duration_s * NS))
        self.topics: dict[str, _TopicState] = {}
        self._skipped: dict[str, str] = {}
        self.writer = BagWriter(self.output, options, self._bag_context(),
                                self.get_clock().now().nanoseconds)
        self._fetches: dict[str, _ParamFetch] = {}
        self._newest_log_ns = 0
        self._params_done: set[str] = set()
        self._before_clock = 0
        self._write_errors = 0
        self._last_error = ''
        self._reported_gaps = 0
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', STATE_QOS)
        self.create_timer(p.discovery_period_s, self._discover, clock=self._wall)
        self.create_timer(0.1, self._tick, clock=self._wall)
        self.create_timer(1.0, self._on_diagnostics, clock=self._wall)
        self.get_logger().info(f'recording into {self.output} '
                               f'({p.compression}, chunks of {p.chunk_size_kib} KiB)')
        self._discover()

    # --- selection and discovery ----------------------------------------------------------
    def selected(self, topic: str) -> bool:
        """True if ``topic`` (a full name) is to be recorded (the selection in force)."""
        p = self.binding.value
        if p.exclude_regex and re.fullmatch(p.exclude_regex, topic):
            return False
        if topic in {self.resolve_topic_name(t) for t in p.topic_list}:
            return True
        if any(part.startswith('_') for part in topic.split('/')):
            return False              # hidden topics only when named explicitly
        return p.all_topics or bool(p.topic_regex and re.fullmatch(p.topic_regex, topic))

    def _on_change(self, old: RecorderParams, new: RecorderParams) -> None:
        # The selection applies from the next discovery on (topics already recorded stay);
        # a new description goes into the bag at once.
        self._node_params[self.get_fully_qualified_name()] = to_flat(new)
        if new.description != old.description:
            self._description = new.description
            try:
                self.writer.set_context(self._bag_context(),
                                        self.get_clock().now().nanoseconds)
            except BagWriteError as exc:
                self._last_error = str(exc)

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.topics or topic in self._skipped or not self.selected(topic):
                if topic in self.topics:
                    self._count_publishers(topic, self.topics[topic])
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue              # only subscribers so far: wait for a publisher's QoS
            self._subscribe(topic, types[0], [i.qos_profile for i in infos])
            if len(types) > 1:
                self.get_logger().warning(f'{topic} has several types {types}: recording '
                                          f'{types[0]} only')
        if self.binding.value.record_node_parameters:
            self._fetch_parameters()

    def _subscribe(self, topic: str, type_name: str, offered: list[QoSProfile]) -> None:
        try:
            cls = message_class(type_name)
            schema = full_schema(type_name)
            self.writer.add_topic(topic, type_name, schema, [qos_to_dict(q) for q in offered],
                                  type_hash(type_name))
        except (SchemaError, BagWriteError) as exc:
            self._skipped[topic] = str(exc)
            self.get_logger().warning(f'not recording {topic}: {exc}')
            return
        state = _TopicState(type_name, publishers=len(offered), max_publishers=len(offered))
        self.topics[topic] = state
        qos = subscription_qos(offered, self.binding.value.qos_depth)
        # rclpy types the callback as one-argument; it also calls it as (msg, MessageInfo).
        on_message = self._callback(topic, state)
        self.create_subscription(cls, topic, on_message, qos, raw=True)  # type: ignore[arg-type]
        self.get_logger().info(f'recording {topic} [{type_name}] '
                               f'({qos.reliability.name.lower()})')

    def _callback(self, topic: str, state: _TopicState) -> Callable[[bytes, Any], None]:
        def on_message(data: bytes, info: Any) -> None:
            now = self.get_clock().now().nanoseconds
            if now == 0:
                self._before_clock += 1   # use_sim_time and no /clock yet: no time to log
                return
            seq = info.get('publication_sequence_number') if isinstance(info, dict) else None
            if seq is not None:
                if state.last_seq is not None and seq > state.last_seq + 1 and \
                        state.max_publishers == 1 and \
                        self._count_publishers(topic, state) == 1:
                    # (The count is from the last discovery: a publisher may have come since,
                    # its numbers are its own, not a gap. So the graph is asked again.)
                    state.gaps += seq - state.last_seq - 1
                if state.first_seq is None:
                    state.first_seq = seq
                state.last_seq = seq
            state.received += 1
            sent = info.get('source_timestamp') if isinstance(info, dict) else None
            self._newest_log_ns = max(self._newest_log_ns, now)
            try:
                self.writer.write(topic, data, now, sent or now, seq or 0)
            except BagWriteError as exc:
                self._write_errors += 1
                self._last_error = str(exc)
                self.get_logger().error(self._last_error, throttle_duration_sec=1.0)
        return on_message

    def _count_publishers(self, topic: str, state: _TopicState) -> int:
        state.publishers = self.count_publishers(topic)
        state.max_publishers = max(state.max_publishers, state.publishers)
        return state.max_publishers

    def _on_sigint(self, _signum: int, _frame: Any) -> None:
        # Python runs this between any two bytecodes: only note it (no locks, no raise).
        self._sigint = True

    def _tick(self) -> None:
        if self._sigint:
            # Ctrl-C: shut down from a plain callback; spin ends, run_node destroys the node,
            # destroy_node closes the bag. (SIGTERM: rclpy's handler shuts down by itself.)
            self.context.try_shutdown()
            return
        try:
            self.writer.tick(self.get_clock().now().nanoseconds)
        except BagWriteError as exc:
            self._write_errors += 1
            self._last_error = str(exc)
            self.get_logger().error(self._last_error, throttle_duration_sec=1.0)
        self._advance_fetches()

    # --- parameters of the running nodes --------------------------------------------------
    def _fetch_parameters(self) -> None:
        me = self.get_fully_qualified_name()
        timeout_ns = int(self.binding.value.parameter_timeout_s * NS)
        for name, ns in self.get_node_names_and_namespaces():
            full = (ns.rstrip('/') + '/' + name) if ns != '/' else '/' + name
            if full == me or full in self._fetches or full in self._params_done:
                continue
            self._fetches[full] = _ParamFetch(
                full, self._wall.now().nanoseconds + timeout_ns,
                self.create_client(ListParameters, f'{full}/list_parameters'),
                self.create_client(GetParameters, f'{full}/get_parameters'))

    def _advance_fetches(self) -> None:
        now = self._wall.now().nanoseconds
        for full, fetch in list(self._fetches.items()):
            if now > fetch.deadline_ns:
                self._finish_fetch(fetch, None)
            elif fetch.stage == 'wait' and fetch.list_client.service_is_ready() and \
                    fetch.get_client.service_is_ready():
                fetch.future = fetch.list_client.call_async(ListParameters.Request())
                fetch.stage = 'list'
            elif fetch.stage == 'list' and fetch.future is not None and fetch.future.done():
                fetch.names = list(fetch.future.result().result.names)
                fetch.future = fetch.get_client.call_async(
                    GetParameters.Request(names=fetch.names))
                fetch.stage = 'get'
            elif fetch.stage == 'get' and fetch.future is not None and fetch.future.done():
                values = fetch.future.result().values
                self._finish_fetch(fetch, {n: parameter_value_to_python(v)
                                           for n, v in zip(fetch.names, values)})

    def _finish_fetch(self, fetch: _ParamFetch, values: dict[str, Any] | None) -> None:
        del self._fetches[fetch.name]
        self._params_done.add(fetch.name)
        self.destroy_client(fetch.list_client)
        self.destroy_client(fetch.get_client)
        if values is None:
            self.get_logger().warning(f'no parameters from {fetch.name} within the timeout')
            return
        self._node_params[fetch.name] = values
        model = values.get('model_file')
        if isinstance(model, str) and model:
            self._add_model(model)
        try:
            self.writer.set_context(self._bag_context(), self.get_clock().now().nanoseconds)
        except BagWriteError as exc:
            self._last_error = str(exc)

    def _add_model(self, name: str) -> None:
        try:
            self._models[name] = config_path(name).read_text()
        except (HisControlError, OSError) as exc:
            self.get_logger().warning(f'model file {name} not stored in the bag: {exc}')

    def _bag_context(self) -> BagContext:
        return BagContext(self._description, dict(self._node_params), dict(self._models), {
            'recorded_by': self.get_fully_qualified_name(),
            'started_utc': self._started_utc,
            'use_sim_time': str(bool(self.get_parameter('use_sim_time').value)).lower(),
            'skipped_topics': json.dumps(self._skipped),
        }, __version__)

    # --- status and closing ---------------------------------------------------------------
    def gaps(self) -> int:
        """Messages known to be lost (publication sequence gaps), all topics."""
        return sum(t.gaps for t in self.topics.values())

    def _on_diagnostics(self) -> None:
        gaps = self.gaps()
        level, message = DiagnosticStatus.OK, 'recording'
        if gaps > self._reported_gaps:
            level, message = DiagnosticStatus.WARN, f'{gaps - self._reported_gaps} messages lost'
        if self._write_errors:
            level, message = DiagnosticStatus.ERROR, self._last_error
        self._reported_gaps = gaps
        arr = DiagnosticArray()
        arr.header.stamp = ns_to_stamp(self.get_clock().now().nanoseconds)
        arr.status.append(diag_status('mcap_recorder: bag', str(self.output), level, message, {
            'messages_written': self.writer.message_count,
            'bytes_written': self.writer.bytes_written,
            'files': len(self.writer.files),
            'topics': len(self.topics),
            'lost_sequence_gaps': gaps,
            'lost_by_topic': ', '.join(f'{name} {t.gaps}' for name, t in
                                       sorted(self.topics.items()) if t.gaps) or 'none',
            'dropped_before_clock': self._before_clock,
            'write_errors': self._write_errors,
            'skipped_topics': ', '.join(sorted(self._skipped)) or 'none',
            # What a job waits for before a stage moves the rig, and before it stops the
            # recorder: whose parameters the bag holds, and the newest log time written.
            'parameters_of': ', '.join(sorted(self._node_params)) or 'none',
            'newest_log_time_ns': self._newest_log_ns,
        }))
        self.pub_diag.publish(arr)

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node (every exit path of run_node comes here)."""
        self.close()
        super().destroy_node()

    def close(self) -> None:
        """Write the footer and the final metadata.yaml (idempotent)."""
        if self.writer.closed:
            return
        try:
            self.writer.close()
        except BagWriteError as exc:
            print(f'mcap_recorder: {exc}', flush=True)
            return
        print(f'mcap_recorder: closed {self.output}: {self.writer.message_count} messages on '
              f'{len(self.topics)} topics, {self.gaps()} lost', flush=True)


def main(args: list[str] | None = None) -> None:
    """Record until Ctrl-C, SIGTERM or shutdown; the bag is closed in every case."""
    run_node('mcap_recorder', lambda: McapRecorderNode(quiet_sigint=True), args,
             default_executor='single')
