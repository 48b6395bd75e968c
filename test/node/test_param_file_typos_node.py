"""A node started with a parameter file whose section key is misspelled says so (issue 13).

rclpy skips a section that does not name the node (``sim_rigg:``) without a word; the
parameter binding of every node now logs one WARN line naming the key and the node's name.
Asserted on ``/rosout`` (what ``ros2 topic echo /rosout`` shows), not on log text in a file.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from rcl_interfaces.msg import Log  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from his_control.core.params import Params, param  # noqa: E402
from his_control.ros.params import (ParamBinding, params_files,  # noqa: E402
                                    warn_misspelled_sections)

TYPO = ('/**:\n  ros__parameters:\n    rate_hz: 50.0\n'
        'typo_probee:\n  ros__parameters:\n    rate_hz: 10.0\n'
        'other_node:\n  ros__parameters:\n    rate_hz: 5.0\n')


@dataclass(frozen=True)
class ProbeParams(Params):
    """A one-parameter node for the test."""

    rate_hz: float = param(20.0, 'a rate', lo=0.0, lo_open=True)


def _rosout(node: Node, seen: list[str]) -> Any:
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return node.create_subscription(Log, '/rosout', lambda m: seen.append(m.msg), qos)


def test_params_files_reads_only_ros_args() -> None:
    assert params_files(['prog', '--params-file', 'x.yaml', '--ros-args', '--params-file',
                         'a.yaml', '-p', 'k:=1', '--params-file', 'b.yaml', '--', 'c']) == [
        'a.yaml', 'b.yaml']


def test_the_binding_warns_about_a_misspelled_section(ros_context: Any, executor: Any,
                                                      tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / 'params.yaml'
    path.write_text(TYPO)
    listener = Node('typo_listener', context=ros_context)
    executor.add_node(listener)
    seen: list[str] = []
    _rosout(listener, seen)
    monkeypatch.setattr(sys, 'argv', ['typo_probe', '--ros-args', '--params-file', str(path)])
    node = Node('typo_probe', context=ros_context)
    executor.add_node(node)
    binding = ParamBinding(node, ProbeParams)
    assert binding.value.rate_hz == 20.0, 'the misspelled section is not read (as rclpy)'
    expected = (f"parameter file {path}: section 'typo_probee' is not read for node "
                "'/typo_probe' (did you mean 'typo_probe'?): its parameters are ignored")
    assert spin_until(executor, lambda: expected in seen, 20.0), seen
    # Directly: the same line, and nothing about a section for another node.
    assert warn_misspelled_sections(node, ['typo_probe', '--ros-args', '--params-file',
                                           str(path)]) == [expected]
    assert warn_misspelled_sections(node, ['typo_probe']) == []
