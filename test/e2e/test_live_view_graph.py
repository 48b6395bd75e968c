"""The shipped live view on the running loop: ``live_view`` with ``config/live_view.yaml`` beside
the simulated rig and the loop (separate processes, real time, the controller active), and the
independent Foxglove client (``test/foxglove_client.py``: Node.js, ``@foxglove/ws-protocol``,
``@foxglove/rosmsg2-serialization``) subscribed to every topic the shipped layout plots that the
graph has. Every message path of the layout evaluates on the decoded messages to a finite
number, and every JointState index it uses names the joint the layout assumes. Skipped with the
reason where node or npm is missing.
"""
from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Any

import pytest
from foxglove_client import npm_modules, run_client
from foxglove_layout import evaluate, joint_at, load, paths, split

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from his_control.orchestration.description import free_tcp_port, start_loop  # noqa: E402
from his_control.orchestration.graph import Graph  # noqa: E402
from his_control.resources import config_path  # noqa: E402

WAIT_S = 90.0
#: What the simulated loop without a sweep publishes of the layout's topics (the real rig's
#: load cell, the sweep's moment and progress are not there).
ABSENT = {'/disturbance/measured', '/disturbance/roll_moment', '/fvi/progress'}


def test_the_layout_s_paths_on_the_running_loop(domain: Any, monkeypatch: pytest.MonkeyPatch,
                                                tmp_path: Path) -> None:
    modules = npm_modules()
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    doc = load()
    wanted = sorted({split(v)[0] for _, _, v in paths(doc)} - ABSENT)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain.domain_id)
    node = rclpy.create_node('live_view_graph_probe', context=ctx)
    status: dict[str, str] = {}

    def on_diag(msg: DiagnosticArray) -> None:
        for s in msg.status:
            if s.name == 'live_view: server':
                status.clear()
                status.update({kv.key: kv.value for kv in s.values})
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    port = free_tcp_port()
    try:
        with Graph(domain.domain_id, tmp_path / 'logs', env=dict(os.environ)) as graph:
            start_loop(graph, params={'lqr_controller': {'autostart': True,
                                                         'mode': 'active'}})
            graph.start('live_view', params_files=[config_path('live_view.yaml')],
                        params={'port': port, 'nice': 0, 'discovery_period_s': 0.5})
            served = [f'{t} forwarded' for t in wanted]

            def all_served() -> bool:
                graph.check_alive()
                executor.spin_once(timeout_sec=0.1)
                return all(key in status for key in served)
            deadline = time.monotonic() + WAIT_S
            while not all_served():
                assert time.monotonic() < deadline, f'not all of {wanted} served: {status}'
            events = run_client(tmp_path, modules, {
                'url': f'ws://127.0.0.1:{port}', 'subscribe': wanted, 'count': 3,
                'timeout_ms': int(WAIT_S * 1000)}, timeout_s=WAIT_S + 10)
            graph.check_alive()
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert {'event': 'done', 'code': 0} in events, events[-5:]
    decoded: dict[str, list[Any]] = {}
    for e in events:
        if e['event'] == 'message':
            decoded.setdefault(e['topic'], []).append(e['decoded'])
    assert sorted(decoded) == wanted
    checked = 0
    for pid, kind, value in paths(doc):
        topic, path, _ = split(value)
        if topic in ABSENT or kind != 'path':
            continue
        for msg in decoded[topic]:
            number = evaluate(msg, path)
            assert isinstance(number, (int, float)) and math.isfinite(number), \
                f'{pid}: {value} = {number!r}'
            joint = joint_at(topic, path)
            if joint is not None:
                index = int(path.split('[')[1].rstrip(']'))
                assert msg['name'][index] == joint, f'{pid}: {value}: {msg["name"]}'
            checked += 1
    assert checked >= 30
    assert decoded['/diagnostics'] and all('status' in m for m in decoded['/diagnostics'])
