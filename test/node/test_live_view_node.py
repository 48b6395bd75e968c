"""``live_view`` as a process, watched by an independent Foxglove client (Node.js, npm).

A talker in this process publishes known messages (JointState, Vector3Stamped, FluidPressure,
each value a function of its index, so every decoded message can be checked exactly) and a
topic the view must not serve. The client (``test/foxglove_client.py``: ``@foxglove/ws-protocol``
over the WebSocket, ``@foxglove/rosmsg`` + ``@foxglove/rosmsg2-serialization`` to decode)
subscribes, decodes and prints JSON; the test checks the decoded values against what was
published, the schemas against the recorder's, the throttle, the on-demand subscriptions, the
refusals (client publish, parameters) when not enabled and both when enabled, and that the
server listens on 127.0.0.1 only. Skipped with the reason where node or npm is missing.
Every wait is on an event (a status, a message, a count); timeouts only bound a failure.
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, Iterator

import pytest
from conftest import BackgroundExecutor, spin_until
from foxglove_client import npm_modules, read_events, run_client, start_client

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import Vector3Stamped  # noqa: E402
from rclpy.context import Context  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from his_control.core.units import NS  # noqa: E402
from his_control.orchestration.description import free_tcp_port  # noqa: E402
from his_control.orchestration.graph import Graph  # noqa: E402
from his_control.recording.schemas import full_schema  # noqa: E402
from his_control.ros.msgs import STATE_QOS, ns_to_stamp  # noqa: E402

WAIT_S = 60.0
RATE_HZ = 100.0          # the talker's rate
LIMIT_HZ = 10.0          # the throttled topic's limit
SERVED = {'/actuator/state': 'sensor_msgs/msg/JointState',
          '/roll/measured': 'geometry_msgs/msg/Vector3Stamped',
          '/his/pressure/p1': 'sensor_msgs/msg/FluidPressure'}
HIDDEN = '/secret/not_served'
T0_NS = 1_700_000_000 * NS + 123_456_789


def values(i: int) -> dict[str, Any]:
    """What message ``i`` of every topic carries."""
    return {'stamp_ns': T0_NS + i * 5_000_000, 'motor': 0.25 * i, 'piston': -1e-4 * i,
            'speed': math.sin(i), 'roll': 1e-3 * i + 1e-9, 'pressure': 2e5 + 10.5 * i}


@pytest.fixture
def localhost(monkeypatch: pytest.MonkeyPatch) -> None:
    """Discovery on this host only (before the context is made, and for live_view)."""
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


@pytest.fixture
def ctx(localhost: None, ros_context: Context) -> Context:
    """The test's rclpy context (conftest's, on its own domain), discovery on this host."""
    return ros_context


class Talker:
    """Publishes message i of each topic at RATE_HZ; keeps the newest live_view status and
    what arrives on the topics clients may publish on."""

    def __init__(self, context: Context) -> None:
        self.node = rclpy.create_node('live_view_talker', context=context)
        self.i = 0
        self.status: dict[str, str] = {}
        self.received: dict[str, list[Any]] = {'/operator/note': [], '/actuator/speed_cmd': []}
        self.pub_state = self.node.create_publisher(JointState, 'actuator/state', STATE_QOS)
        self.pub_roll = self.node.create_publisher(Vector3Stamped, 'roll/measured', STATE_QOS)
        self.pub_p1 = self.node.create_publisher(FluidPressure, 'his/pressure/p1', STATE_QOS)
        self.pub_hidden = self.node.create_publisher(String, HIDDEN, STATE_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.node.create_subscription(String, 'operator/note',
                                      self.received['/operator/note'].append, 10)
        self.node.create_subscription(JointState, 'actuator/speed_cmd',
                                      self.received['/actuator/speed_cmd'].append, 10)
        self.node.create_timer(1.0 / RATE_HZ, self._tick)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == 'live_view: server':
                self.status = {kv.key: kv.value for kv in status.values}

    def _tick(self) -> None:
        v = values(self.i)
        stamp = ns_to_stamp(v['stamp_ns'])
        js = JointState(name=['his_motor', 'his_piston'], position=[v['motor'], v['piston']],
                        velocity=[v['speed'], 0.0], effort=[])
        js.header.stamp = stamp
        js.header.frame_id = 'base_link'
        self.pub_state.publish(js)
        roll = Vector3Stamped()
        roll.header.stamp = stamp
        roll.header.frame_id = 'base_link'
        roll.vector.x = v['roll']
        self.pub_roll.publish(roll)
        p1 = FluidPressure(fluid_pressure=v['pressure'], variance=4.0)
        p1.header.stamp = stamp
        p1.header.frame_id = 'his_p1'
        self.pub_p1.publish(p1)
        self.pub_hidden.publish(String(data=f'secret {self.i}'))
        self.i += 1

    def served(self) -> int:
        return int(self.status.get('topics_served', -1))


def start_view(graph: Graph, port: int, **params: object) -> None:
    graph.start('live_view', params={
        'topics': ','.join(t.lstrip('/') for t in SERVED), 'port': port, 'nice': 0,
        'discovery_period_s': 0.2, 'rate_limits': f'his/pressure/p1:{LIMIT_HZ}', **params})


def index_of(stamp: dict[str, int]) -> int:
    ns = int(stamp['sec']) * NS + int(stamp['nanosec'])
    i, rest = divmod(ns - T0_NS, 5_000_000)
    assert rest == 0, f'stamp {stamp} is no message of the talker'
    return i


def listening_addresses(port: int) -> set[str]:
    """Local addresses of the TCP sockets listening on ``port`` (from /proc/net/tcp{,6})."""
    found = set()
    for name in ('tcp', 'tcp6'):
        path = Path('/proc/net') / name
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            addr, hexport = fields[1].split(':')
            if int(hexport, 16) == port and fields[3] == '0A':       # 0A: LISTEN
                if len(addr) == 8:
                    found.add('.'.join(str(int(addr[i:i + 2], 16)) for i in (6, 4, 2, 0)))
                else:
                    found.add(addr)
    return found


@pytest.fixture
def talker(ctx: Context) -> Iterator[Talker]:
    """The talker, spun on a thread of its own for the test; an error there fails it."""
    t = Talker(ctx)
    bg = BackgroundExecutor(ctx)
    bg.executor.add_node(t.node)
    try:
        yield t
    finally:
        bg.close()
    assert bg.errors == []


def test_decoded_values_equal_the_published_ones(talker: Talker, domain: Any,
                                                 tmp_path: Path) -> None:
    modules = npm_modules()
    port = free_tcp_port()
    with Graph(domain.domain_id, tmp_path / 'logs', env=dict(os.environ)) as graph:
        start_view(graph, port)
        assert spin_until_true(lambda: talker.served() == len(SERVED), graph), \
            f'live_view never served {len(SERVED)} topics: {talker.status}'
        assert listening_addresses(port) == {'127.0.0.1'}
        # Nothing is subscribed until a client asks for it.
        assert all(talker.node.count_subscribers(t) == 0 for t in SERVED)
        client, out = start_client(tmp_path, modules, {
            'url': f'ws://127.0.0.1:{port}', 'subscribe': list(SERVED), 'count': 8,
            'timeout_ms': int(WAIT_S * 1000)})
        try:
            assert spin_until_true(lambda: all(
                talker.node.count_subscribers(t) == 1 for t in SERVED), graph), \
                'live_view did not subscribe when the client did'
            client.wait(timeout=WAIT_S)
        finally:
            if client.poll() is None:
                client.kill()
                client.wait()
        events = read_events(out)
        # The client gone, so are the subscriptions.
        assert spin_until_true(lambda: all(
            talker.node.count_subscribers(t) == 0 for t in SERVED), graph), \
            'live_view kept its subscriptions after the client left'
        # (The status comes once a second: wait for one from after the client.)
        assert spin_until_true(lambda: int(talker.status.get(
            '/his/pressure/p1 dropped by throttle', 0)) > 0 and int(talker.status.get(
                '/his/pressure/p1 forwarded', 0)) >= 8, graph), talker.status
        status = dict(talker.status)
    assert {'event': 'done', 'code': 0} in events, events[-5:]
    opened = [e for e in events if e['event'] == 'open']
    assert opened and opened[0]['protocol'] == 'foxglove.sdk.v1'
    info = next(e for e in events if e['event'] == 'serverInfo')
    assert 'clientPublish' not in info['capabilities']
    assert 'parameters' not in info['capabilities']
    advertised = {e['topic']: e for e in events if e['event'] == 'advertise'}
    assert set(advertised) == set(SERVED), 'only the chosen topics are advertised'
    assert HIDDEN not in advertised
    for topic, type_name in SERVED.items():
        ch = advertised[topic]
        assert (ch['encoding'], ch['schemaEncoding'], ch['schemaName']) == \
            ('cdr', 'ros2msg', type_name)
        assert ch['schema'] == full_schema(type_name), 'the schema the recorder writes'
    messages = [e for e in events if e['event'] == 'message']
    by_topic: dict[str, list[dict[str, Any]]] = {t: [] for t in SERVED}
    for m in messages:
        by_topic[m['topic']].append(m)
    for topic, got in by_topic.items():
        assert len(got) == 8, f'{topic}: {len(got)} messages'
        for m in got:
            d = m['decoded']
            i = index_of(d['header']['stamp'])
            v = values(i)
            if topic == '/actuator/state':
                assert d['header']['frame_id'] == 'base_link'
                assert d['name'] == ['his_motor', 'his_piston']
                assert d['position'] == [v['motor'], v['piston']]
                assert d['velocity'] == [v['speed'], 0.0]
                assert d['effort'] == []
            elif topic == '/roll/measured':
                assert d['vector'] == {'x': v['roll'], 'y': 0.0, 'z': 0.0}
            else:
                assert d['header']['frame_id'] == 'his_p1'
                assert (d['fluid_pressure'], d['variance']) == (v['pressure'], 4.0)
    # The throttle: the limited topic's messages at most LIMIT_HZ, the others all. Judged on
    # the indices (the talker publishes one every 1 / RATE_HZ, on a loaded machine with
    # some jitter: the throttle goes by the publisher's source timestamps).
    p1 = [index_of(m['decoded']['header']['stamp']) for m in by_topic['/his/pressure/p1']]
    state = [index_of(m['decoded']['header']['stamp']) for m in by_topic['/actuator/state']]
    per = RATE_HZ / LIMIT_HZ                     # talker messages per admitted one
    assert (p1[-1] - p1[0]) / (len(p1) - 1) >= 0.7 * per, p1
    assert (state[-1] - state[0]) / (len(state) - 1) < 0.5 * per, state
    assert int(status['/actuator/state dropped by throttle']) == 0
    assert int(status['/his/pressure/p1 forwarded']) >= 8


def spin_until_true(predicate: Any, graph: Graph) -> bool:
    """Wait (the talker spins on its own thread) until ``predicate()``; False after WAIT_S
    or when a node process died (RuntimeError with its log)."""
    import time
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        graph.check_alive()
        if predicate():
            return True
        time.sleep(0.02)
    return bool(predicate())


def test_client_publish_and_parameters_refused_unless_enabled(talker: Talker, domain: Any,
                                                              tmp_path: Path) -> None:
    modules = npm_modules()
    port = free_tcp_port()
    note = {'topic': '/operator/note', 'schemaName': 'std_msgs/msg/String',
            'schema': full_schema('std_msgs/msg/String'), 'message': {'data': 'hello rig'}}
    cmd = {'topic': '/actuator/speed_cmd', 'schemaName': 'sensor_msgs/msg/JointState',
           'schema': full_schema('sensor_msgs/msg/JointState'),
           'message': {'header': {'stamp': {'sec': 1, 'nanosec': 2}, 'frame_id': ''},
                       'name': ['his_motor'], 'position': [], 'velocity': [99.0],
                       'effort': []}}
    with Graph(domain.domain_id, tmp_path / 'logs', env=dict(os.environ)) as graph:
        start_view(graph, port)
        assert spin_until_true(lambda: talker.served() == len(SERVED), graph)
        # The older subprotocol (what @foxglove/ws-protocol names): refused in the
        # handshake by foxglove-sdk 0.30.3 (doc/live_view.md).
        old = run_client(tmp_path, modules, {
            'url': f'ws://127.0.0.1:{port}', 'subprotocols': ['foxglove.websocket.v1'],
            'exit_on_error': True, 'timeout_ms': int(WAIT_S * 1000)})
        refused = run_client(tmp_path, modules, {
            'url': f'ws://127.0.0.1:{port}', 'publish': [note],
            'get_parameters': ['max_rate_hz'], 'exit_on_status': 2,
            'timeout_ms': int(WAIT_S * 1000)})
        assert talker.received['/operator/note'] == []
        graph.stop()
        graph.nodes.clear()
        port = free_tcp_port()
        start_view(graph, port, allow_client_publish=True,
                   client_publish_topics='operator/note', allow_parameters=True)
        assert spin_until_true(lambda: talker.served() == len(SERVED) and
                               int(talker.status.get('port', 0)) == port, graph)
        client, out = start_client(tmp_path, modules, {
            'url': f'ws://127.0.0.1:{port}', 'publish': [note, cmd],
            'get_parameters': ['max_rate_hz', 'host'], 'timeout_ms': int(WAIT_S * 1000)},
            name='publisher')
        try:
            assert spin_until_true(lambda: bool(talker.received['/operator/note']) and
                                   int(talker.status.get('client_messages_refused', 0))
                                   > 0, graph), (talker.status, read_events(out))
        finally:
            client.kill()
            client.wait()
        allowed = read_events(out)
    assert [e['event'] for e in old] == ['error', 'done'], old
    info = next(e for e in refused if e['event'] == 'serverInfo')
    assert 'clientPublish' not in info['capabilities']
    assert 'parameters' not in info['capabilities']
    statuses = [e['message'] for e in refused if e['event'] == 'status']
    assert sorted(statuses) == ['Server does not support clientPublish capability',
                                'Server does not support parameters capability'], statuses
    assert not any(e['event'] == 'parameterValues' for e in refused)
    # Enabled: the note arrives as sent; the motor command is refused (not in the list).
    assert talker.received['/operator/note'][0].data == 'hello rig'
    assert talker.received['/actuator/speed_cmd'] == []
    info = next(e for e in allowed if e['event'] == 'serverInfo')
    assert {'clientPublish', 'parameters'} <= set(info['capabilities'])
    params = [e for e in allowed if e['event'] == 'parameterValues']
    assert params, allowed
    got = {p['name']: p['value'] for p in params[0]['parameters']}
    assert got == {'max_rate_hz': 0.0, 'host': '127.0.0.1'}


def test_a_taken_port_is_refused_with_the_reason(ctx: Context, domain: Any,
                                                 tmp_path: Path) -> None:
    import socket
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        sock.listen()
        port = sock.getsockname()[1]
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain.domain_id))
        result = subprocess.run(
            [str(Path(sys.executable).parent / 'live_view'), '--ros-args', '-p',
             f'port:={port}', '-p', 'nice:=0'], capture_output=True, text=True, timeout=WAIT_S,
            env=env)
    assert result.returncode == 2, result.stdout + result.stderr
    assert f'cannot serve on 127.0.0.1:{port}' in result.stdout


def test_selection_and_limits_change_at_run_time(ctx: Context) -> None:
    """In process, no client: a live change of the selection unadvertises what left it, a new
    limit takes effect, a bad value is refused with the reason and changes nothing."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from his_control.ros.live_view import LiveViewNode
    talker = Talker(ctx)
    view = LiveViewNode(context=ctx, parameter_overrides=[
        Parameter('topics', value=','.join(SERVED)), Parameter('port', value=0),
        Parameter('discovery_period_s', value=0.1)])
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(talker.node)
    executor.add_node(view)
    try:
        assert spin_until(executor, lambda: set(view.server.topics) == set(SERVED), WAIT_S)
        assert view.server.topics['/actuator/state'] == 'sensor_msgs/msg/JointState'
        assert listening_addresses(view.server.port) == {'127.0.0.1'}
        result = view.set_parameters([Parameter('topics', value='actuator/state'),
                                      Parameter('rate_limits', value='actuator/state:25')])
        assert all(r.successful for r in result)
        assert set(view.server.topics) == {'/actuator/state'}
        assert view.topics['/actuator/state'].throttle.period_ns == 40_000_000
        bad = view.set_parameters([Parameter('topic_regex', value='(')])[0]
        assert not bad.successful and 'not a regular expression' in bad.reason
        assert view.binding.value.topic_regex == ''
        # The next discoveries do not bring the dropped topics back.
        seen = talker.i
        assert spin_until(executor, lambda: talker.i > seen + 30, WAIT_S)
        assert set(view.server.topics) == {'/actuator/state'}
    finally:
        executor.remove_node(view)
        executor.remove_node(talker.node)
        view.destroy_node()
        talker.node.destroy_node()
        executor.shutdown()
