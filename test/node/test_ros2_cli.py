"""The nodes as the real ``ros2`` command line sees them (ros2cli 0.32.2, Jazzy).

The CLI comes from ``../shared/ros2-tools`` (see ``test/ros2_tools.py``; without it these
tests skip). The node executables run from this venv, the CLI from that one; they meet over
DDS on a claimed domain (loopback only).

* ``ros2 param describe``: start-only parameters are read-only, the open bound of
  ``max_speed_rad_s`` is above 0 and said so, ``autostart`` is described;
* ``ros2 param set``: a double array (``design.q_diag``) is taken at run time, a read-only
  parameter and ``use_sim_time`` are refused;
* ``ros2 param dump`` then ``ros2 param load``: every writable parameter loads (the dumped
  ``design.q_diag: []`` included), only the read-only ones are refused, as read-only;
* ``ros2 service call .../change_state`` with a transition the state does not have, and
  ``ros2 lifecycle set``: success=false, the node lives on and takes the valid ones.
"""
from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path
from typing import Any, Iterator

import pytest
import ros2_tools
from conftest import spin_until
from ros2_tools import Cli, dumped

rclpy = pytest.importorskip('rclpy')

from rcl_interfaces.srv import ListParameters  # noqa: E402

from his_control.domains import claim_domain  # noqa: E402
from his_control.orchestration.graph import Graph  # noqa: E402

READY_S = 90.0


@pytest.fixture(scope='module')
def tools_venv() -> Path:
    return ros2_tools.tools_venv()


def _wait_spinning(ctx: Any, names: list[str], graph: Graph) -> None:
    """Until each node answers list_parameters (it spins), or fail with its log."""
    from rclpy.executors import SingleThreadedExecutor
    probe = rclpy.create_node('cli_probe', context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(probe)
    try:
        for name in names:
            client = probe.create_client(ListParameters, f'/{name}/list_parameters')
            deadline = time.monotonic() + READY_S
            answered = False
            while not answered and time.monotonic() < deadline:
                graph.check_alive()
                if spin_until(executor, client.service_is_ready, 0.5):
                    future = client.call_async(ListParameters.Request())
                    answered = spin_until(executor, future.done, 5.0)
            assert answered, f'{name} never answered'
    finally:
        executor.remove_node(probe)
        probe.destroy_node()
        executor.shutdown()


@pytest.fixture(scope='module')
def running(tools_venv: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cli]:
    """sim_rig, lqr_controller and fvi_sweep running as processes, and the CLI."""
    import rclpy as rc
    from rclpy.context import Context
    tmp = tmp_path_factory.mktemp('cli')
    with claim_domain() as claim:
        env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
        with Graph(claim.domain_id, tmp / 'logs', env=env) as graph:
            graph.start('sim_rig')
            graph.start('lqr_controller')
            graph.start('fvi_sweep', params={'output_dir': str(tmp / 'fvi')})
            ctx = Context()
            rc.init(context=ctx, domain_id=claim.domain_id)
            try:
                _wait_spinning(ctx, ['sim_rig', 'lqr_controller', 'fvi_sweep'], graph)
            finally:
                rc.try_shutdown(context=ctx)
            with Cli(claim.domain_id) as cli:
                yield cli
            graph.check_alive()          # every request above left every node alive


def _describe(cli: Cli, node: str, *names: str) -> str:
    result = cli.graph('param', 'describe', node, *names)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def _blocks(text: str) -> dict[str, str]:
    """``ros2 param describe`` output split per parameter."""
    out: dict[str, str] = {}
    for block in text.split('Parameter name: ')[1:]:
        name, _, rest = block.partition('\n')
        out[name.strip()] = rest
    return out


def test_describe_tells_what_is_start_only_and_the_true_bounds(running: Cli) -> None:
    rig = _blocks(_describe(running, '/sim_rig', 'physics_rate_hz', 'model_file',
                            'actuator.max_speed_rad_s', 'fault_left.mode', 'use_sim_time'))
    for name in ('physics_rate_hz', 'model_file', 'actuator.max_speed_rad_s', 'use_sim_time'):
        assert 'Read only: true' in rig[name], (name, rig[name])
    assert 'Read only' not in rig['fault_left.mode']        # live: a fault set at run time
    ctrl = _blocks(_describe(running, '/lqr_controller', 'max_speed_rad_s', 'autostart',
                             'design.q_diag'))
    lines = dict(line.strip().split(': ', 1) for line in ctrl['max_speed_rad_s'].splitlines()
                 if ': ' in line)
    assert 0.0 < float(lines['Min value']) < 1e-300 and float(lines['Max value']) == 5000.0
    assert '(> 0' in lines['Description']
    described = dict(line.strip().split(': ', 1) for line in ctrl['autostart'].splitlines()
                     if ': ' in line)
    assert len(described['Description']) > 20 and 'Read only: true' in ctrl['autostart']
    assert 'Type: double array' in ctrl['design.q_diag']


def test_dump_then_load_round_trips(running: Cli, tmp_path: Path) -> None:
    for node in ('/lqr_controller', '/sim_rig'):
        dump = running.graph('param', 'dump', node)
        assert dump.returncode == 0, dump.stderr
        path = tmp_path / f'{node.strip("/")}.yaml'
        path.write_text(dump.stdout)
        if node == '/lqr_controller':
            assert 'q_diag:' in dump.stdout
        described = _blocks(_describe(running, node, *sorted(dumped(dump.stdout))))
        read_only = {n for n, text in described.items() if 'Read only: true' in text}
        load = running.graph('param', 'load', node, str(path))
        out = load.stdout + load.stderr
        ok = {line.split()[2] for line in out.splitlines() if line.endswith('successful')}
        failed = {line.split()[2]: line for line in out.splitlines()
                  if line.startswith('Set parameter') and ' failed' in line}
        assert ok | set(failed) == set(described), out
        assert set(failed) == read_only, out
        assert all('read-only' in line for line in failed.values()), out
        if node == '/lqr_controller':
            assert 'design.q_diag' in ok, out


def test_set_takes_a_double_array_and_refuses_read_only(running: Cli) -> None:
    result = running.graph('param', 'set', '/lqr_controller', 'design.q_diag',
                           '[1.0, 1.0, 1000.0, 1000000.0]')
    assert 'Set parameter successful' in result.stdout, result.stdout + result.stderr
    result = running.graph('param', 'get', '/lqr_controller', 'design.q_diag')
    assert '1000000.0' in result.stdout, result.stdout + result.stderr
    for node, name, value in (('/sim_rig', 'physics_rate_hz', '2000.0'),
                              ('/lqr_controller', 'use_sim_time', 'true'),
                              ('/lqr_controller', 'max_speed_rad_s', '0.0')):
        result = running.graph('param', 'set', node, name, value)
        assert 'Setting parameter failed' in result.stdout + result.stderr, (name, result)
    result = running.graph('param', 'get', '/lqr_controller', 'use_sim_time')
    assert 'False' in result.stdout, result.stdout


#: A service call whose answer can be asked for again (a query, or a request that must be
#: refused anyway) gets this long per try.
CALL_TRY_S = 30.0


def _call_again_if_lost(cli: Cli, *args: str) -> subprocess.CompletedProcess[str]:
    """``ros2 service call`` for a request that may be repeated, repeated when no answer came.

    Each call is a new process, so the server must first discover the caller's response
    reader; rmw_fastrtps waits only 100 ms for that and otherwise drops the response ("client
    will not receive response", ros2/rmw_fastrtps#467), and ``ros2 service call`` then waits
    for it forever. On a loaded machine discovery takes longer than that (seen: a refused
    change_state to fvi_sweep answered nothing in 120 s, with one core kept busy).
    """
    for _ in range(ros2_tools.GRAPH_TRIES - 1):
        try:
            return cli('service', 'call', *args, timeout_s=CALL_TRY_S)
        except subprocess.TimeoutExpired:
            continue
    return cli('service', 'call', *args)


def _change_state(cli: Cli, node: str, transition_id: int, target: str | None = None) -> str:
    """The change_state answer. A request the node must refuse (``target`` None) is asked
    again if the answer was lost. A transition that may take place (to ``target``) is not
    blindly repeated: when its answer is lost (rmw_fastrtps#467, above) the node's state says
    whether it took place; only if it did not is the request sent again."""
    args = (f'{node}/change_state', 'lifecycle_msgs/srv/ChangeState',
            f'{{transition: {{id: {transition_id}}}}}')
    if target is None:
        result = _call_again_if_lost(cli, *args)
    else:
        for _ in range(ros2_tools.GRAPH_TRIES - 1):
            try:
                result = cli('service', 'call', *args, timeout_s=CALL_TRY_S)
                break
            except subprocess.TimeoutExpired:
                if _state(cli, node) == target:
                    return f'success=True (the answer was lost; {node} is {target})'
        else:
            result = cli('service', 'call', *args)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def _state(cli: Cli, node: str) -> str:
    """The state's label, from the get_state service (``ros2 lifecycle get`` needs the
    graph discovered first: seconds per call)."""
    result = _call_again_if_lost(cli, f'{node}/get_state', 'lifecycle_msgs/srv/GetState')
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout.split("label='")[1].split("'")[0]


@pytest.mark.parametrize('node', ['/lqr_controller', '/fvi_sweep'])
def test_invalid_lifecycle_requests_answer_false_and_the_node_lives(running: Cli,
                                                                    node: str) -> None:
    result = running.graph('lifecycle', 'get', node)
    assert result.stdout.startswith('unconfigured'), result.stdout + result.stderr
    assert 'success=False' in _change_state(running, node, 3)       # activate, unconfigured
    result = running.graph('lifecycle', 'set', node, 'configure')
    assert 'Transitioning successful' in result.stdout, result.stdout + result.stderr
    assert 'success=False' in _change_state(running, node, 1)       # configure, inactive
    result = running.graph('lifecycle', 'set', node, 'activate')
    assert 'Transitioning successful' in result.stdout, result.stdout + result.stderr
    assert 'success=False' in _change_state(running, node, 1)       # configure, active
    assert 'success=False' in _change_state(running, node, 10)      # an intermediate id
    assert _state(running, node) == 'active'
    assert 'success=True' in _change_state(running, node, 4, 'inactive')  # deactivate
    assert _state(running, node) == 'inactive'
