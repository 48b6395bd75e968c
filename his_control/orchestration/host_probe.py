"""A monitoring node for a graph spread over hosts: run on one host, it says what it hears.

    python -m his_control.orchestration.host_probe --out status.json \\
        --topic roll/estimate=sensor_msgs/msg/JointState \\
        --topic actuator/speed_cmd=sensor_msgs/msg/JointState --source

It subscribes each ``--topic`` (reliable, 2000 deep: it keeps every message its publishers
send) and ``/diagnostics``, and records each message's header stamp and its receipt time
(the middleware's reception timestamp, wall clock, ns). With ``--source`` also
``actuator/speed_cmd/source`` (the controller's ``publish_command_source``: which sample each
command used), for the loop's latency.

Its status goes to ``--out`` (JSON, replaced atomically at most every 0.2 s when it changed):
per topic the count, the first and newest stamp and the nodes publishing it; the nodes it
sees on the graph; the newest ``mcap_recorder: bag`` status values. SIGINT or SIGTERM end it:
it then writes the final status with every (stamp, receipt) pair (``"final": true``).

A process of its own, so it runs on the host under test (``Graph.start_command`` with the
host's prefix and environment) while the test or benchmark reads its file.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import time
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import TimeReference

from his_control.ros.msgs import message_class, stamp_to_ns

#: Every message kept (the publishers' queues are shorter).
DEEP = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
SOURCE_TOPIC = 'actuator/speed_cmd/source'
RECORDER_STATUS = 'mcap_recorder: bag'


class HostProbe:
    """The node and what it heard."""

    def __init__(self, node: Node, topics: dict[str, str], source: bool) -> None:
        self.node = node
        self.rows: dict[str, list[tuple[int, int]]] = {}
        self.recorder: dict[str, str] = {}
        self.changed = True
        for topic, type_name in topics.items():
            self._subscribe(topic, message_class(type_name))
        if source:
            self.sources: list[tuple[int, int]] = []
            node.create_subscription(TimeReference, SOURCE_TOPIC, self._on_source, DEEP)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, DEEP)

    def _subscribe(self, topic: str, cls: Any) -> None:
        rows: list[tuple[int, int]] = []
        self.rows[topic] = rows

        def callback(msg: Any, info: Any) -> None:
            # Receipt: the middleware's reception time (wall clock), not this callback's,
            # which a backlog in this process's executor would delay.
            at = info.get('received_timestamp') if isinstance(info, dict) else None
            rows.append((stamp_to_ns(msg.header.stamp), int(at or time.time_ns())))
            self.changed = True
        # rclpy passes the MessageInfo to a callback of two (required) parameters.
        self.node.create_subscription(cls, topic, callback, DEEP)  # type: ignore[arg-type]

    def _on_source(self, msg: TimeReference) -> None:
        self.sources.append((stamp_to_ns(msg.header.stamp), stamp_to_ns(msg.time_ref)))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == RECORDER_STATUS:
                self.recorder = {kv.key: kv.value for kv in status.values}
                self.changed = True

    def status(self, final: bool) -> dict[str, Any]:
        """What it heard so far (with ``final`` every row)."""
        topics = {}
        for topic, rows in self.rows.items():
            publishers = sorted({i.node_name for i in
                                 self.node.get_publishers_info_by_topic(topic)})
            topics[topic] = {'count': len(rows), 'first': rows[0][0] if rows else None,
                             'last': rows[-1][0] if rows else None,
                             'publishers': publishers}
            if final:
                topics[topic]['rows'] = rows
        out: dict[str, Any] = {
            'pid': os.getpid(), 'final': final, 'topics': topics, 'recorder': self.recorder,
            'nodes': sorted(n for n in self.node.get_node_names() if n != self.node.get_name())}
        if final and hasattr(self, 'sources'):
            out['sources'] = self.sources
        return out


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Replace ``path`` with ``data`` at once (a reader never sees half a file)."""
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)


def read_status(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """A probe's status file, or None before the first."""
    try:
        data: dict[str, Any] = json.loads(Path(path).read_text())
        return data
    except (OSError, ValueError):
        return None


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--out', required=True, type=Path)
    parser.add_argument('--topic', action='append', default=[],
                        help='TOPIC=pkg/msg/Type (repeatable)')
    parser.add_argument('--source', action='store_true', help=f'also {SOURCE_TOPIC}')
    parser.add_argument('--name', default='host_probe')
    opts = parser.parse_args(argv)
    topics = dict(t.split('=', 1) for t in opts.topic)
    stop = []
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    node = Node(opts.name)
    probe = HostProbe(node, topics, opts.source)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    last_write = 0.0
    try:
        while not stop:
            executor.spin_once(timeout_sec=0.05)
            if probe.changed and time.monotonic() - last_write > 0.2:
                probe.changed = False
                last_write = time.monotonic()
                write_json(opts.out, probe.status(final=False))
        write_json(opts.out, probe.status(final=True))
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
