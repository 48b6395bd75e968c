"""The package as a ROS user brings it up: ``ros2 launch`` and ``ros2 run`` of every node.

A colcon workspace of the package (``install/setup.bash`` sourced), the real ros2cli and
``ros2 launch`` from ``../shared/ros2-tools`` (``test/ros2_tools.py``; without it these tests
skip with the reason):

* ``sim_rig.launch.py`` in a namespace, with a config folder and a parameter file of the
  test's own, the controller active and aggressive, recording: every node comes up, the
  controller reaches active through launch's lifecycle events, a valid estimate flows, every
  node runs with the parameters of those files (under the namespace), Ctrl-C ends every
  process with exit 0, no FATAL line and no traceback, and the bag holds the run;
* ``hardware_rig.launch.py`` on the simulated devices (``sim_rig`` in devices mode, started
  here): the drivers come up, ``motor_drive`` and ``roll_actuator`` stay inactive with the
  drive disabled until the operator activates them (``ros2 lifecycle set``), the controller
  commands the drive, and Ctrl-C disables the drive and ends every process cleanly;
* every node executable by ``ros2 run``, at once: each one's ``ros2 param dump`` loads back
  with ``ros2 param load`` (only read-only parameters refused, as read-only), and Ctrl-C
  ends each with exit 0, no FATAL line, no traceback.

Waits are for events (a state, a message, a status), bounded only to fail; all traffic stays
on loopback.
"""
from __future__ import annotations

import ast
import re
import shutil
from pathlib import Path
from typing import Any, Callable, Iterator

import pytest
import yaml

import ros2_tools
from ros2_tools import Cli, Run, dumped, lifecycle_set, wait_for

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from his_control.core.params import load_node_yaml  # noqa: E402
from his_control.orchestration.description import HARDWARE_NODES, LOOP  # noqa: E402
from his_control.orchestration.description import NODES, RECORDED_TOPICS  # noqa: E402
from his_control.orchestration.graph import Graph  # noqa: E402
from his_control.orchestration.sim_operator import start_devices  # noqa: E402
from his_control.recording.bag_reader import read_bag  # noqa: E402
from his_control.sim.iio_device import rig_device  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope='module')
def cli(workspace: Path) -> Iterator[Cli]:
    with ros2_tools.claimed_cli(workspace) as cli:
        yield cli


class Probe:
    """A node in this process on the CLI's domain: the newest message of each topic heard."""

    def __init__(self, domain_id: int) -> None:
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node('launch_probe', context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.estimates: list[JointState] = []
        self.diags: dict[str, Any] = {}
        self.heard: dict[str, int] = {}

    def estimate(self, topic: str) -> None:
        self.node.create_subscription(JointState, topic, self.estimates.append, 10)

    def diagnostics(self) -> None:
        def on_diag(msg: DiagnosticArray) -> None:
            for s in msg.status:
                self.diags[s.name] = {'level': s.level, 'message': s.message,
                                      **{v.key: v.value for v in s.values}}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 50)

    def until(self, predicate: Callable[[], bool], what: str, *runs: Run) -> None:
        def spun() -> bool:
            self.executor.spin_once(timeout_sec=0.05)
            return predicate()
        wait_for(spun, what, *runs)

    def valid_estimate(self) -> bool:
        return any(m.name[:2] == ['roll', 'estimate_valid'] and m.position[1] == 1.0
                   for m in self.estimates[-5:])

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@pytest.fixture
def probe(cli: Cli) -> Iterator[Probe]:
    p = Probe(int(cli.env['ROS_DOMAIN_ID']))
    try:
        yield p
    finally:
        p.close()


def lifecycle_state(cli: Cli, node: str) -> str:
    result = cli.graph('lifecycle', 'get', node)
    return result.stdout.strip().split(' ')[0] if result.returncode == 0 else ''


def param_dump(cli: Cli, node: str) -> dict[str, Any]:
    """``ros2 param dump NODE``, flattened."""
    result = cli.graph('param', 'dump', node)
    assert result.returncode == 0, result.stdout + result.stderr
    return dumped(result.stdout)


#: asyncio's words when a child's exit status was taken before its watcher could read it.
LOST_STATUS = re.compile(r'Unknown child process pid (\d+), will report returncode 255')
DIED = re.compile(r'process has died \[pid (\d+), exit code (-?\d+)')


def ended_cleanly(run: Run, processes: int) -> None:
    """Ctrl-C: launch and every process it started exit 0, no FATAL, no traceback.

    One race is not the node's: Ctrl-C in a terminal reaches every process of the group,
    and launch then signals each one itself; when a node has already ended by then,
    ``Popen.send_signal`` polls it and so reaps it before asyncio's child watcher does. The
    watcher then says 'Unknown child process pid N, will report returncode 255' and launch
    reports exit code 255 for that node (CPython's ThreadedChildWatcher race,
    python/cpython#86276; seen once in a fresh-clone suite, for one lvdt_driver). Its
    status is lost to launch, so that node is neither counted clean nor failed: every other
    one must have finished cleanly (at least half of them), and nothing else may have died.
    """
    code = run.ctrl_c(timeout_s=60.0)
    text = run.text()
    assert code == 0, text[-5000:]
    assert 'FATAL' not in text and 'Traceback' not in text, text[-5000:]
    lost = set(LOST_STATUS.findall(text))
    died = DIED.findall(text)
    assert all(pid in lost and status == '255' for pid, status in died), text[-5000:]
    clean = len(re.findall(r'process has finished cleanly', text))
    # (most must show their exit code: a race that took them all would prove nothing)
    assert clean + len(died) == processes and 2 * len(died) <= processes, text[-5000:]
    if died:
        print(f'\n(launch lost the exit status of pids {[d[0] for d in died]} to the '
              f'child-watcher race; the other {clean} finished cleanly)')


def test_sim_rig_launch_in_a_namespace_with_its_files_recording(
        cli: Cli, probe: Probe, tmp_path: Path) -> None:
    # The operator's config folder: the installed one with one value of their own, and a
    # parameter file given after it.
    config = tmp_path / 'config'
    shutil.copytree(ROOT / 'config', config)
    est_file = config / 'roll_estimator.yaml'
    est = yaml.safe_load(est_file.read_text())
    est['roll_estimator']['ros__parameters']['pair_tolerance_s'] = 0.0009
    est_file.write_text(yaml.safe_dump(est))
    override = tmp_path / 'override.yaml'
    override.write_text(yaml.safe_dump({
        'lqr_controller': {'ros__parameters': {'max_speed_rad_s': 123.0}},
        'live_view': {'ros__parameters': {'port': 0}}}))      # any free port
    bag = tmp_path / 'bag'
    probe.estimate('/rig1/roll/estimate')
    probe.diagnostics()
    run = Run(cli, tmp_path / 'launch.log', 'launch', 'his_control', 'sim_rig.launch.py',
              'namespace:=rig1', 'mode:=active', 'preset:=aggressive', 'record:=true',
              f'bag:={bag}', f'config_dir:={config}', f'params_file:={override}',
              'live_view:=true')
    overrides = {'lqr_controller': {'mode': 'active', 'design.preset': 'aggressive',
                                    'max_speed_rad_s': 123.0}}    # the arguments, the file
    try:
        probe.until(probe.valid_estimate, 'a valid estimate on /rig1/roll/estimate', run)
        wait_for(lambda: lifecycle_state(cli, '/rig1/lqr_controller') == 'active',
                 'the controller active', run)
        for name in LOOP:
            dumped = param_dump(cli, f'/rig1/{name}')
            expected = {**load_node_yaml(config / str(NODES[name].config), name),
                        **NODES[name].params, **overrides.get(name, {})}
            expected.pop('autostart', None)          # launch's lifecycle events instead
            wrong = {k: (v, dumped.get(k)) for k, v in expected.items() if dumped.get(k) != v}
            assert not wrong, f'{name} does not run with its files: {wrong}'
        assert param_dump(cli, '/rig1/roll_estimator')['pair_tolerance_s'] == 0.0009
        # the live view: its file and the override, its topics in the namespace, localhost

        def served(topic: str) -> bool:
            return f'{topic} clients' in probe.diags.get('live_view: server', {})
        probe.until(lambda: served('/rig1/roll/estimate') and served('/diagnostics'),
                    'the live view serving /rig1/roll/estimate and /diagnostics', run)
        view = probe.diags['live_view: server']
        assert view['address'].startswith('ws://127.0.0.1:') and view['port'] != '0', view
        assert view['client_publish'] == 'off' and view['parameters'] == 'off', view
        assert run.proc.poll() is None, run.text()[-5000:]
    except BaseException:
        run.kill()
        raise
    ended_cleanly(run, len(LOOP) + 2)       # the loop, the recorder, the live view
    recorded = read_bag(bag)
    assert recorded.ok, recorded.damage
    assert set(recorded.topics) <= {t if t.startswith('/') else f'/rig1/{t}'
                                    for t in RECORDED_TOPICS['sim']}, list(recorded.topics)
    for topic in ('/rig1/roll/estimate', '/rig1/actuator/speed_cmd', '/rig1/sim/truth'):
        assert recorded.on(topic), (topic, list(recorded.topics))


def test_hardware_rig_launch_on_the_simulated_devices(cli: Cli, probe: Probe,
                                                      tmp_path: Path) -> None:
    domain = int(cli.env['ROS_DOMAIN_ID'])
    probe.diagnostics()
    probe.estimate('/roll/estimate')
    with Graph(domain, tmp_path / 'device_logs',
               env=dict(cli.env, PYTHONPATH='')) as devices:
        _, drivers_file = start_devices(devices, tmp_path, 1.0)
        run = Run(cli, tmp_path / 'launch.log', 'launch', 'his_control',
                  'hardware_rig.launch.py', 'use_sim_time:=true', 'mode:=active',
                  f'params_file:={drivers_file}')
        try:
            probe.until(probe.valid_estimate, 'a valid estimate from the LVDT drivers', run)
            wait_for(lambda: lifecycle_state(cli, '/lqr_controller') == 'active',
                     'the controller active', run)
            # Without enable_drive the drive and the roll actuator wait for the operator.
            assert lifecycle_state(cli, '/motor_drive') == 'inactive'
            assert lifecycle_state(cli, '/roll_actuator') == 'inactive'
            probe.until(lambda: probe.diags.get('sim_rig: rig', {}).get('drive_state') ==
                        'switch_on_disabled', 'the drive disabled', run)
            lifecycle_set(cli, '/motor_drive', 'activate')
            probe.until(lambda: probe.diags.get('sim_rig: rig', {}).get('drive_state') ==
                        'operation_enabled', 'the drive enabled by the operator', run)
            probe.until(lambda: probe.diags.get('motor_drive: drive', {}).get(
                'lifecycle_state') == 'active', 'motor_drive active', run)
            devices.check_alive()
            assert run.proc.poll() is None, run.text()[-5000:]
        except BaseException:
            run.kill()
            raise
        ended_cleanly(run, len(HARDWARE_NODES))
        probe.until(lambda: probe.diags.get('sim_rig: rig', {}).get('drive_state') ==
                    'switch_on_disabled', 'the drive disabled after Ctrl-C')


def _exponent(value: Any) -> bool:
    """A double (or doubles) that str() writes with an exponent."""
    items = value if isinstance(value, list) else [value]
    return any(isinstance(v, float) and 'e' in str(v) for v in items)


def node_executables() -> set[str]:
    """The node executables setup.py installs (its NODES table), read with ast."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', '') == 'NODES':
            return set(ast.literal_eval(node.value))
    raise AssertionError('setup.py has no NODES table')


#: How each node executable is started by ``ros2 run`` for the round trip (beyond defaults):
#: a folder of the test's own where it writes or reads.
def _run_args(tmp: Path) -> dict[str, tuple[str, ...]]:
    dev = rig_device(tmp / 'dev')
    reference = sorted((ROOT / 'bags' / 'reference' / 'passive_step').glob('*.mcap'))[0]
    return {
        'sim_rig': (),
        'lvdt_driver': ('-p', 'side:=left'),
        'roll_estimator': (),
        'lqr_controller': (),
        'fvi_sweep': ('-p', f'output_dir:={tmp / "fvi"}'),
        'motor_drive': (),
        'pressure_sensors': ('-p', f'iio.device_dir:={dev.dir}', '-p', 'stuck_time_s:=3600.0'),
        'roll_actuator': ('-p', f'dac.device_dir:={dev.dir}'),
        'mcap_recorder': ('-p', 'topics:=/diagnostics', '-p', f'output:={tmp / "bag"}'),
        'bag_player': ('-p', f'bag:={reference}', '-p', 'loop:=true', '-p',
                       'topics:=/sim/truth', '-p', 'publish_clock:=false'),
        'control_loop': ('-r', '__ns:=/composed'),
        'live_view': ('-p', 'port:=0'),
    }


def test_every_node_by_ros2_run_round_trips_its_parameters_and_ends_cleanly(
        cli: Cli, tmp_path: Path) -> None:
    args = _run_args(tmp_path)
    assert set(args) == node_executables(), 'a node executable without a case here'
    runs = {exe: Run.node(cli, tmp_path / f'{exe}.log', exe, *extra)
            for exe, extra in args.items()}
    try:
        targets = {exe: f'/{exe}' for exe in args}
        targets['control_loop'] = '/composed/roll_estimator'
        loaded: dict[str, int] = {}
        for exe, node in targets.items():
            dump = None

            def got_dump(node: str = node) -> bool:
                nonlocal dump
                result = cli.graph('param', 'dump', node)
                dump = result.stdout if result.returncode == 0 else None
                return dump is not None
            wait_for(got_dump, f'ros2 param dump {node}', runs[exe])
            assert dump is not None
            path = tmp_path / f'{exe}.params.yaml'
            path.write_text(dump)
            load = cli.graph('param', 'load', node, str(path))
            out = load.stdout + load.stderr
            said = {ln.split()[2]: ln for ln in out.splitlines()
                    if ln.startswith('Set parameter ')}
            assert set(said) == set(dumped(dump)), f'{node}: not every parameter loaded\n{out}'
            refused = {k: ln for k, ln in said.items() if not ln.endswith('successful')}
            loaded[node] = len(said) - len(refused)
            values = dumped(dump)
            # ros2 param load reads a double whose str() has an exponent (1e-05) as a string
            # (ros2/ros2cli#834, ros2/rclpy#1672, open in Jazzy): the node refuses the type
            # and keeps its value. Every other refusal is of a read-only parameter.
            bad = {k: ln for k, ln in refused.items() if 'read-only' not in ln and not (
                _exponent(values[k]) and 'Wrong parameter type' in ln)}
            assert not bad, f'{node}:\n{out}'
        for exe, run in runs.items():
            assert run.proc.poll() is None, f'{exe} exited\n{run.text()}'
        # Live parameters were set again (the player's are all start-only: none).
        assert loaded['/lqr_controller'] > 10 and loaded['/sim_rig'] > 10, loaded
    finally:
        codes = {exe: run.ctrl_c(timeout_s=60.0) for exe, run in runs.items()}
    for exe, run in runs.items():
        text = run.text()
        assert codes[exe] == 0, f'{exe}: exit {codes[exe]}\n{text[-3000:]}'
        assert 'FATAL' not in text and 'Traceback' not in text, f'{exe}:\n{text[-3000:]}'
