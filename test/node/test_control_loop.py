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
from conftest import spin_while_progress

rclpy = pytest.importorskip('rclpy')

from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState, TimeReference  # noqa: E402

from his_control.ros import control_loop  # noqa: E402
from his_control.orchestration.graph import Graph  # noqa: E402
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


#: The loop's nodes besides the rig: on sim time (a node-keyed file: ``--ros-args -p
#: use_sim_time:=true`` would reach the rig too, which refuses it as the clock source).
SIM_TIME_NODES = ('lvdt_left', 'lvdt_right', 'roll_estimator', 'lqr_controller')
#: Commands judged, after half a second of sim time (the nodes matching each other).
WINDOW = 400
SAMPLE_NS = 5_000_000


@pytest.mark.parametrize('kind', ['events', 'single'])
def test_the_composed_loop_closes_the_loop(kind: str, domain: Any, ros_context: Any,
                                           executor: Any, tmp_path: Path) -> None:
    """Rig, drivers, estimator and an active controller in one process: every command is
    traced to the sample behind it, and every sample gets its own command.

    In lock step on sim time (as ``his_experiment`` runs the loop): the rig publishes a
    sample and steps on only once the command stamped at or after it is in, so no sample is
    superseded however slow or loaded the machine, and a command's stamp (the controller's
    sim clock) is exactly its sample's. How fast the loop is in real time is
    ``bench/bench_loop.py``'s business (the ``composed`` variant), not a test's."""
    params = tmp_path / 'loop.yaml'
    keyed: dict[str, Any] = {name: {'ros__parameters': {'use_sim_time': True}}
                             for name in SIM_TIME_NODES}
    keyed['lqr_controller']['ros__parameters'].update(
        autostart=True, mode='active', publish_command_source=True)
    for side in ('lvdt_left', 'lvdt_right'):
        # Publishing from the second sane reading (not the sixth): until the drivers publish,
        # most samples get no command and cost the rig its lock-step timeout each.
        keyed[side]['ros__parameters']['recovery_samples'] = 1
    # A generous wait for each command (a loaded machine may take long): a command the loop
    # did not deliver in 2 s is a miss (the rig steps on), which the checks below see as a
    # sample without a command of its own. Up to twice real time when the machine can.
    keyed['sim_rig'] = {'ros__parameters': {
        'publish_clock': True, 'lockstep': True, 'real_time_factor': 2.0,
        'lockstep_timeout_s': 2.0}}
    params.write_text(yaml.safe_dump(keyed))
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
    warm_up_ns = 500_000_000
    with Graph(domain.domain_id, tmp_path / 'logs') as graph:
        proc = graph.start('control_loop', params_files=[params], params={'executor': kind})

        def settled() -> list[tuple[int, int]]:
            # The first half second of sim time (the nodes matching each other, the rig
            # waiting out its timeout for samples no node heard) is not the steady loop.
            return [x for x in sources if x[0] >= sources[0][0] + warm_up_ns] if sources else []

        def progress() -> int:
            graph.check_alive()
            return len(sources)
        # However slow the machine: the wait fails only when no command comes for a minute
        # (the process starting under load included).
        assert spin_while_progress(executor, lambda: len(settled()) >= WINDOW, progress,
                                   stall_s=60.0), \
            f'{len(sources)} traced commands, then none for 60 s\n{proc.log_tail()}'
        window = settled()[:WINDOW]
        # Every traced command arrived on the command topic itself (waited for while the
        # process still runs).
        traced = {c for c, _ in window}
        assert spin_while_progress(executor, lambda: traced <= set(commands),
                                   lambda: len(traced.intersection(commands)),
                                   stall_s=30.0), \
            f'{len(traced - set(commands))} traced commands never arrived'
        graph.check_alive()
    samples = [s for _, s in window]
    steps = [b - a for a, b in zip(samples, samples[1:])]
    # Lock step: each sample has exactly one command of its own, in order. (The controller
    # takes the newest estimate only and drops stale ones, issue 13; in lock step no newer
    # estimate can exist before the command of this one is out, so none is dropped.)
    assert all(s == SAMPLE_NS for s in steps), \
        f'samples without a command, repeated or out of order: steps {sorted(set(steps))[:5]}'
    lag = np.array([c - s for c, s in window])
    # Issued on the controller's sim clock before the rig stepped on (a lock-step miss, the
    # rig stepping on after its timeout, would show as a later stamp).
    assert lag.min() >= 0, 'a command stamped before its sample'
    assert lag.max() == 0, f'commands issued after the rig stepped on: {np.unique(lag)[:5]}'
    assert proc.popen.returncode == 0, proc.log_tail()
