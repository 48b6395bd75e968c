"""mcap_recorder with real rclpy: counts, QoS matching, context, losses, signals."""
from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path
from typing import Any, Iterator

import pytest
import yaml

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rosbags.rosbag2 import Reader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from his_control.core.errors import ConfigError  # noqa: E402
from his_control.recording.bag_reader import read_bag, recover_bag  # noqa: E402
from his_control.orchestration.graph import Graph  # noqa: E402
from his_control.ros.mcap_recorder import McapRecorderNode  # noqa: E402
from his_control.ros.msgs import SENSOR_QOS, STATE_QOS  # noqa: E402

TS = get_typestore(Stores.ROS2_JAZZY)
RELIABLE_DEEP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                           reliability=ReliabilityPolicy.RELIABLE)


def recorder(ctx: Any, out: Path, **params: Any) -> McapRecorderNode:
    overrides = {'output': str(out), 'discovery_period_s': 0.1, **params}
    return McapRecorderNode(context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()])


@pytest.fixture
def spinning(executor: Any) -> Iterator[threading.Event]:
    """Spin ``executor`` on a thread while the returned event is set."""
    run = threading.Event()
    stop = threading.Event()

    def loop() -> None:
        while not stop.is_set():
            if run.is_set():
                executor.spin_once(timeout_sec=0.005)
            else:
                time.sleep(0.002)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    run.set()
    try:
        yield run
    finally:
        stop.set()
        thread.join(timeout=5.0)


def publish_at(pubs: list[Any], rate_hz: float, duration_s: float) -> int:
    """Publish JointStates numbered 0.. on every publisher at ``rate_hz``; the count."""
    n = int(rate_hz * duration_s)
    start = time.monotonic()
    for i in range(n):
        while time.monotonic() < start + i / rate_hz:
            time.sleep(0.0001)
        msg = JointState(name=['i'], position=[float(i)])
        for p in pubs:
            p.publish(msg)
    return n


def prime(pubs: list[Any], ready: Any, timeout_s: float = 20.0) -> None:
    """Publish position -1 markers until ``ready()``: then both sides of every match exist.

    (A publisher that counts a subscription may still send before the reader has matched
    it; what a reliable reader has received once, it receives from then on.)
    """
    deadline = time.monotonic() + timeout_s
    marker = JointState(name=['i'], position=[-1.0])
    while not ready():
        assert time.monotonic() < deadline, 'the recorder never received a marker'
        for p in pubs:
            p.publish(marker)
        time.sleep(0.01)


def numbered(reader: Any, topic: str) -> list[float]:
    """The message numbers (position[0] >= 0) recorded on ``topic``, in order."""
    out = []
    for c, _, raw in reader.messages():
        if c.topic == topic:
            value = float(TS.deserialize_cdr(raw, c.msgtype).position[0])
            if value >= 0.0:
                out.append(value)
    return out


def wait_matched(pubs: list[Any], subscribers: int, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while any(p.get_subscription_count() < subscribers for p in pubs):
        assert time.monotonic() < deadline, 'the recorder never subscribed'
        time.sleep(0.02)
    time.sleep(0.2)


def test_records_three_topics_at_1khz(ros_context: Any, executor: Any, spinning: Any,
                                      tmp_path: Path) -> None:
    out = tmp_path / 'bag'
    rec = recorder(ros_context, out, topics='rate/a,rate/b', topic_regex='/rate/c.*',
                   exclude_regex='/rate/ignored', description='1 kHz test')
    executor.add_node(rec)
    source = rclpy.create_node('rate_source', context=ros_context)
    source.declare_parameter('model_file', 'models/paper_t0.yaml')
    executor.add_node(source)
    pubs = [source.create_publisher(JointState, 'rate/a', RELIABLE_DEEP),
            source.create_publisher(JointState, 'rate/b', STATE_QOS),
            source.create_publisher(JointState, 'rate/c_best_effort', SENSOR_QOS)]
    ignored = source.create_publisher(JointState, 'rate/ignored', STATE_QOS)
    wait_matched(pubs, 1)
    prime(pubs, lambda: len(rec.topics) == 3 and all(t.received for t in rec.topics.values()))
    primers = sum(t.received for t in rec.topics.values())
    n = publish_at(pubs + [ignored], 1000.0, 2.0)
    deadline = time.monotonic() + 5.0
    while sum(t.received for t in rec.topics.values()) < primers + 3 * n and \
            time.monotonic() < deadline:
        time.sleep(0.05)
    spinning.clear()
    time.sleep(0.05)
    best_effort = rec.topics['/rate/c_best_effort']
    rec.close()
    assert set(rec.topics) == {'/rate/a', '/rate/b', '/rate/c_best_effort'}
    with Reader(out) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        qos = {c.topic: c.ext.offered_qos_profiles[0].reliability.name.lower()
               for c in reader.connections}
        values = {t: numbered(reader, t) for t in counts}
    assert sum(counts.values()) == sum(t.received for t in rec.topics.values())
    expected = [float(i) for i in range(n)]
    assert values['/rate/a'] == expected, 'in order, none lost, none doubled'
    assert values['/rate/b'] == expected
    # Best effort may lose a sample; what it loses the sequence numbers account for.
    assert len(values['/rate/c_best_effort']) >= 0.98 * n
    assert best_effort.received + best_effort.gaps == \
        best_effort.last_seq - best_effort.first_seq + 1
    assert qos == {'/rate/a': 'reliable', '/rate/b': 'reliable',
                   '/rate/c_best_effort': 'best_effort'}
    bag = read_bag(out)
    assert bag.ok and bag.context.description == '1 kHz test'
    assert bag.context.node_parameters['/rate_source']['model_file'] == 'models/paper_t0.yaml'
    assert bag.context.models['models/paper_t0.yaml'].count('den:') == 1
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == sum(counts.values())


def test_losses_are_counted_and_reported(ros_context: Any, executor: Any, spinning: Any,
                                         tmp_path: Path) -> None:
    rec = recorder(ros_context, tmp_path / 'bag', topics='lossy', qos_depth=1)
    executor.add_node(rec)
    probe = rclpy.create_node('probe', context=ros_context)
    executor.add_node(probe)
    diags: list[Any] = []
    probe.create_subscription(DiagnosticArray, '/diagnostics', diags.append, STATE_QOS)
    pub = probe.create_publisher(JointState, 'lossy', RELIABLE_DEEP)
    wait_matched([pub], 1)
    pub.publish(JointState())
    deadline = time.monotonic() + 5.0
    while not rec.topics.get('/lossy') or rec.topics['/lossy'].received < 1:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    spinning.clear()                        # the recorder stops taking: its queue of 1 fills
    time.sleep(0.05)
    for _ in range(300):
        pub.publish(JointState())
    time.sleep(0.3)
    spinning.set()
    state = rec.topics['/lossy']
    deadline = time.monotonic() + 5.0
    while state.received + state.gaps < 301 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert state.received + state.gaps == 301
    assert state.gaps > 250

    def lost_reported() -> bool:
        for arr in diags:
            for st in arr.status:
                values = {kv.key: kv.value for kv in st.values}
                if st.name == 'mcap_recorder: bag' and \
                        values.get('lost_sequence_gaps') == str(state.gaps):
                    return True
        return False
    deadline = time.monotonic() + 3.0
    while not lost_reported():
        assert time.monotonic() < deadline, 'no /diagnostics with the loss count'
        time.sleep(0.05)
    rec.close()


def test_refuses_to_record_nothing(ros_context: Any, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match='nothing to record'):
        recorder(ros_context, tmp_path / 'bag')


def test_sigint_sigterm_close_and_sigkill_leaves_a_readable_bag(ros_context: Any,
                                                                tmp_path: Path) -> None:
    """Three recorder processes on one topic; each stopped by another signal."""
    domain = ros_context.get_domain_id()
    node = rclpy.create_node('sig_source', context=ros_context)
    pub = node.create_publisher(JointState, 'sig/data', RELIABLE_DEEP)
    # messages_written of each recorder, one entry per diagnostic (1 Hz), in order.
    reports: dict[str, list[int]] = {}

    def on_diagnostics(arr: DiagnosticArray) -> None:
        for st in arr.status:
            if st.name == 'mcap_recorder: bag':
                values = {kv.key: kv.value for kv in st.values}
                reports.setdefault(Path(st.hardware_id).name, []).append(
                    int(values['messages_written']))

    def written(name: str) -> int:
        return reports[name][-1] if reports.get(name) else 0
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, STATE_QOS)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    sigs = {'int': signal.SIGINT, 'term': signal.SIGTERM, 'kill': signal.SIGKILL}
    with Graph(domain, tmp_path / 'logs') as graph:
        procs = {name: graph.start('mcap_recorder', name=f'rec_{name}', params={
            'topics': 'sig/data', 'output': str(tmp_path / name), 'discovery_period_s': 0.1,
            'chunk_interval_s': 0.2}) for name in sigs}
        deadline = time.monotonic() + 20.0
        while pub.get_subscription_count() < 3:
            assert time.monotonic() < deadline, 'recorders did not subscribe'
            graph.check_alive()
            time.sleep(0.05)
        # Markers until every recorder says (on /diagnostics) it has written one.
        deadline = time.monotonic() + 20.0
        while not all(written(name) > 0 for name in sigs):
            assert time.monotonic() < deadline, f'recorders not receiving: {reports}'
            pub.publish(JointState(name=['i'], position=[-1.0]))
            ex.spin_once(timeout_sec=0.01)
        markers = {name: written(name) for name in sigs}     # at least these many markers
        n = publish_at([pub], 500.0, 1.0)

        def settled(name: str) -> bool:
            # Everything published is written (markers still in flight too: two reports a
            # second apart agree), and the recorder's 0.1 s tick has had a whole second to
            # put the last chunk (chunk_interval_s 0.2) on disk.
            r = reports.get(name, [])
            return len(r) >= 2 and r[-1] == r[-2] >= markers[name] + n
        deadline = time.monotonic() + 30.0
        while not all(settled(name) for name in sigs):
            assert time.monotonic() < deadline, f'recorders not done writing: {reports}'
            graph.check_alive()
            ex.spin_once(timeout_sec=0.05)
        for name, sig in sigs.items():
            os.killpg(procs[name].popen.pid, sig)
        codes = {name: p.popen.wait(timeout=15) for name, p in procs.items()}
    ex.remove_node(node)
    ex.shutdown()
    node.destroy_node()
    assert codes == {'int': 0, 'term': 0, 'kill': -signal.SIGKILL}
    expected = [float(i) for i in range(n)]
    for name in ('int', 'term'):
        bag = read_bag(tmp_path / name)
        assert bag.ok, bag.damage
        with Reader(tmp_path / name) as reader:
            assert reader.message_count == len(bag.messages)
            assert numbered(reader, '/sig/data') == expected
    killed = read_bag(tmp_path / 'kill')
    assert len(killed.damage) == 1 and 'no footer' in str(killed.damage[0])
    assert '\n' not in str(killed.damage[0])
    values = [float(m.position[0]) for _, m in killed.decoded('/sig/data')]
    assert [v for v in values if v >= 0.0] == expected
    meta = yaml.safe_load((tmp_path / 'kill' / 'metadata.yaml').read_text())
    assert meta['rosbag2_bagfile_information']['relative_file_paths'] == ['kill_0.mcap']
    recover_bag(tmp_path / 'kill', tmp_path / 'kill_recovered')
    with Reader(tmp_path / 'kill_recovered') as reader:
        assert numbered(reader, '/sig/data') == expected


def test_selection_and_description_change_at_run_time(ros_context: Any, executor: Any,
                                                      spinning: Any, tmp_path: Path) -> None:
    rec = recorder(ros_context, tmp_path / 'bag', topics='live/a')
    executor.add_node(rec)
    source = rclpy.create_node('live_source', context=ros_context)
    executor.add_node(source)
    pubs = [source.create_publisher(JointState, t, RELIABLE_DEEP) for t in ('live/a', 'live/b')]
    wait_matched(pubs[:1], 1)
    assert '/live/b' not in rec.topics
    results = rec.set_parameters([Parameter('topics', value='live/a,live/b'),
                                  Parameter('description', value='changed')])
    assert all(r.successful for r in results)
    assert not rec.set_parameters([Parameter('compression', value='lz4')])[0].successful
    wait_matched(pubs, 1)
    assert set(rec.topics) == {'/live/a', '/live/b'}
    spinning.clear()
    time.sleep(0.05)
    rec.close()
    bag = read_bag(tmp_path / 'bag')
    assert bag.context.description == 'changed'
    assert bag.context.node_parameters['/mcap_recorder']['topics'] == 'live/a,live/b'
