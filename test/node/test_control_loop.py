"""The composed loop (``control_loop``) and the executor parameter every node has."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState, TimeReference  # noqa: E402

from his_control.ros import control_loop  # noqa: E402
from his_control.ros.graph import Graph  # noqa: E402
from his_control.ros.msgs import stamp_to_ns  # noqa: E402
from his_control.ros.runner import make_executor  # noqa: E402

BIN = Path(sys.executable).parent


def test_options_and_ros_args_are_split(tmp_path: Path) -> None:
    (tmp_path / 'x.yaml').write_text('lvdt_left:\n  ros__parameters: {stroke_m: 0.05}\n')
    x = str(tmp_path / 'x.yaml')
    argv = ['control_loop', '--nodes', 'lvdt_left,roll_estimator', '--ros-args', '-p',
            'use_sim_time:=true', '--params-file', x]
    opts = control_loop.parse(argv)
    assert opts.names == ['lvdt_left', 'roll_estimator']
    assert control_loop.user_ros_args(argv) == ['-p', 'use_sim_time:=true',
                                                '--params-file', x]


@pytest.mark.parametrize('nodes', ['sim_rig,bogus', 'sim_rig,sim_rig', ','])
def test_unknown_or_repeated_nodes_are_refused(nodes: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        control_loop.parse(['control_loop', '--nodes', nodes])
    assert exc.value.code == 2
    assert '--nodes' in capsys.readouterr().err


def test_an_unknown_executor_is_refused(domain: Any) -> None:
    from his_control.core.errors import ConfigError
    with pytest.raises(ConfigError, match='executor'):
        make_executor('fastest')
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain.domain_id))
    result = subprocess.run([str(BIN / 'roll_estimator'), '--ros-args', '-p',
                             'executor:=fastest'], capture_output=True, text=True, timeout=60,
                            env=env)
    assert result.returncode == 2, result.stdout + result.stderr
    assert "executor='fastest'" in result.stdout and 'Traceback' not in result.stderr


@pytest.mark.parametrize('kind', ['events', 'single'])
def test_the_composed_loop_closes_the_loop(kind: str, domain: Any, ros_context: Any,
                                           executor: Any, tmp_path: Path) -> None:
    """Rig, drivers, estimator and an active controller in one process: every command is
    traced to the sample behind it, and the commands follow the rig's samples."""
    params = tmp_path / 'loop.yaml'
    params.write_text(yaml.safe_dump({'lqr_controller': {'ros__parameters': {
        'autostart': True, 'mode': 'active', 'publish_command_source': True}}}))
    node = rclpy.create_node('probe', context=ros_context)
    executor.add_node(node)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    sources: list[tuple[int, int]] = []
    commands: list[int] = []
    node.create_subscription(TimeReference, 'actuator/speed_cmd/source',
                             lambda m: sources.append((stamp_to_ns(m.header.stamp),
                                                       stamp_to_ns(m.time_ref))), qos)
    node.create_subscription(JointState, 'actuator/speed_cmd',
                             lambda m: commands.append(stamp_to_ns(m.header.stamp)), qos)
    warm_up_ns = 2_000_000_000
    with Graph(domain.domain_id, tmp_path / 'logs') as graph:
        proc = graph.start('control_loop', params_files=[params], params={'executor': kind})

        def settled() -> list[tuple[int, int]]:
            # The first 2 s (the graph starting, discovery, the executor warming up) are not
            # the loop in its steady state.
            return [x for x in sources if x[0] >= sources[0][0] + warm_up_ns] if sources else []
        assert spin_until(executor, lambda: len(settled()) >= 400, 60.0), proc.log_tail()
        window = settled()[:400]
        # Every traced command arrived on the command topic itself (waited for while the
        # process still runs).
        traced = set(c for c, _ in window)
        assert spin_until(executor, lambda: traced <= set(commands), 10.0), \
            f'{len(traced - set(commands))} traced commands never arrived'
        graph.check_alive()
    samples = [s for _, s in window]
    steps = [b - a for a, b in zip(samples, samples[1:])]
    assert all(s > 0 and s % 5_000_000 == 0 for s in steps), \
        f'commands repeated, out of order or off the samples: {sorted(set(steps))[:5]}'
    # The controller takes the newest estimate only and drops too old ones (issue 13: never
    # work through a backlog): a sample superseded before it got to it has no command of its
    # own. A neighbour's load can stall the process now and then, so the load checks are
    # statistical: most samples get a command, and most commands are fresh.
    skipped = sum(s // 5_000_000 - 1 for s in steps)
    assert skipped <= 100, f'{skipped} of {skipped + 400} samples without a command'
    lag = np.array([c - s for c, s in window])
    assert lag.min() > 0, 'a command stamped before its sample'
    assert np.percentile(lag, 90) < 50_000_000, \
        f'stale commands: lag p90 {np.percentile(lag, 90) / 1e6:.1f} ms'
    assert proc.popen.returncode == 0, proc.log_tail()
