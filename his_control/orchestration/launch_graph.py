"""Launch descriptions of the rig graphs, built from the graph description.

``launch/sim_rig.launch.py`` and ``launch/hardware_rig.launch.py`` call :func:`generate`.
The nodes, their executables, names, config files, fixed parameters, which ones are managed
and the topics a run records all come from :mod:`his_control.orchestration.description`,
the same description that ``his_experiment``, ``control_loop`` and the tests start from.

Each node's parameters are read here from its files, in the order the main job gives them
(the node's own file from ``config_dir``, the rig's files, then ``params_file``), and passed
to the node as one set: a node-keyed file keyed ``lqr_controller`` does not apply to
``/rig1/lqr_controller`` when rcl reads it, so a ``namespace`` would otherwise lose them.

Managed nodes are configured, then activated, by launch's lifecycle events (Jazzy's
``LifecycleNode`` has no autostart): the controller always (in ``mode``), ``motor_drive`` and
``roll_actuator`` only with ``enable_drive:=true`` (otherwise left inactive: the operator
activates them, as the main job asks before it enables the drive), ``fvi_sweep`` (with
``fvi:=true``) is configured only: activating it starts a sweep. ``live_view:=true`` adds
the Foxglove live view (its own file and ``params_file``; it moves nothing).

Needs the ROS 2 launch system (``launch``, ``launch_ros``): a ROS install, or the tools venv
of the tests. Nothing else in the package imports this module.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from launch import LaunchContext, LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, OpaqueFunction,
                            RegisterEventHandler, SetEnvironmentVariable)
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

from his_control.core.errors import ConfigError
from his_control.core.params import load_node_yaml
from his_control.orchestration.description import NODES, RECORDED_TOPICS, RIG_GRAPHS
from his_control.resources import config_path

PACKAGE = 'his_control'
PRESETS = ('moderate', 'aggressive')
MODES = ('passive', 'active')
#: Managed nodes that move the rig when active: activated only with enable_drive:=true.
DRIVES = ('motor_drive', 'roll_actuator')


def installed_config_dir() -> str:
    """The package's config folder as installed (share/his_control/config)."""
    return str(config_path('rig.yaml').parent)


def arguments(rig: str) -> list[DeclareLaunchArgument]:
    """The launch arguments of ``rig``'s graph."""
    args = [
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of every node and topic (e.g. rig1)'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='every node on /clock' + (
                                  ' (sim_rig publishes it)' if rig == 'sim' else '')),
        DeclareLaunchArgument('preset', default_value='moderate', choices=list(PRESETS),
                              description='the LQR design preset'),
        DeclareLaunchArgument('mode', default_value='passive', choices=list(MODES),
                              description='the controller\'s mode once active'),
        DeclareLaunchArgument('config_dir', default_value=installed_config_dir(),
                              description='folder of the nodes\' parameter files, the rig '
                              'file and the models (default: the installed ones)'),
        DeclareLaunchArgument('params_file', default_value='',
                              description='node-keyed parameter files given after the '
                              'config folder\'s (comma-separated; this rig\'s device paths '
                              'and calibrations)'),
        DeclareLaunchArgument('record', default_value='false', choices=['true', 'false'],
                              description='start mcap_recorder with the run\'s topics'),
        DeclareLaunchArgument('bag', default_value='',
                              description='the recorder\'s bag folder (must not exist); '
                              'empty: bags/<UTC time> in the working folder'),
        DeclareLaunchArgument('live_view', default_value='false', choices=['true', 'false'],
                              description='start live_view: the graph in Foxglove or '
                              'Lichtblick at ws://127.0.0.1:8765 (live_view.yaml)'),
        DeclareLaunchArgument('fvi', default_value='false', choices=['true', 'false'],
                              description='add fvi_sweep, configured (activate it to sweep)'),
        DeclareLaunchArgument('log_level', default_value='info',
                              choices=['debug', 'info', 'warn', 'error', 'fatal'],
                              description='every node\'s log level'),
    ]
    if rig == 'hardware':
        args.append(DeclareLaunchArgument(
            'enable_drive', default_value='false', choices=['true', 'false'],
            description='activate motor_drive and roll_actuator at start (false: left '
            'configured and disabled until activated by the operator)'))
    return args


def generate(rig: str) -> LaunchDescription:
    """The launch description of ``rig`` ('sim' or 'hardware')."""
    if rig not in RIG_GRAPHS:
        raise ValueError(f'unknown rig {rig!r} (one of {", ".join(RIG_GRAPHS)})')
    return LaunchDescription([*arguments(rig), OpaqueFunction(function=_graph,
                                                              kwargs={'rig': rig})])


def _flag(context: LaunchContext, name: str) -> bool:
    text = LaunchConfiguration(name).perform(context).strip().lower()
    if text not in ('true', 'false'):
        raise ConfigError(f'launch argument {name}:={text!r}: expected true or false')
    return text == 'true'


def node_parameters(name: str, files: list[Path]) -> dict[str, Any]:
    """The parameters ``files`` give node ``name``, in order (later files win); the node's
    own file (the first) must have its section, the others may not."""
    out: dict[str, Any] = {}
    for i, path in enumerate(files):
        if not path.is_file():
            raise ConfigError(f'parameter file {path} not found')
        try:
            section = load_node_yaml(path, name, warn=lambda _line: None)
            # arrays as lists (launch writes a tuple as a Python tag rcl does not know)
            out.update({k: list(v) if isinstance(v, tuple) else v for k, v in section.items()})
        except ConfigError as exc:
            if i == 0 or 'no section for node' not in str(exc):
                raise
    return out


def _graph(context: LaunchContext, rig: str) -> list[Any]:
    cfg = {k: LaunchConfiguration(k).perform(context) for k in (
        'namespace', 'preset', 'mode', 'config_dir', 'params_file', 'bag', 'log_level')}
    sim_time = _flag(context, 'use_sim_time')
    enable = rig == 'hardware' and _flag(context, 'enable_drive')
    config_dir = Path(cfg['config_dir']).expanduser().resolve()
    if not config_dir.is_dir():
        raise ConfigError(f'config_dir {config_dir} is not a folder')
    extra = [Path(p.strip()).expanduser().resolve()
             for p in cfg['params_file'].split(',') if p.strip()]
    names, rig_files = RIG_GRAPHS[rig]
    names = (*names, *(('fvi_sweep',) if _flag(context, 'fvi') else ()))
    ns = cfg['namespace'].strip('/')
    actions: list[Any] = [
        # Relative names in the files (rig.yaml, models/...) resolve in config_dir first.
        SetEnvironmentVariable('HIS_CONTROL_CONFIG', str(config_dir))]
    for name in names:
        spec = NODES[name]
        own = [config_dir / spec.config] if spec.config else []
        params = node_parameters(name, [*own, *(config_dir / f for f in rig_files), *extra])
        params.update(spec.params)
        params['use_sim_time'] = sim_time
        if name == 'sim_rig':
            params['publish_clock'] = sim_time
            params['use_sim_time'] = False           # the rig is the clock
        if name == 'lqr_controller':
            params.update({'mode': cfg['mode'], 'design.preset': cfg['preset'],
                           'autostart': False})
        if spec.managed:
            params['autostart'] = False              # launch's lifecycle events instead
        actions += _node(spec.executable, name, ns, params, cfg['log_level'], spec.managed,
                         activate=name == 'lqr_controller' or (name in DRIVES and enable),
                         configure=True)
    if _flag(context, 'record'):
        recorder = {'topics': ','.join(RECORDED_TOPICS[rig]), 'use_sim_time': sim_time,
                    'description': f'{rig} rig graph launched by {rig}_rig.launch.py'}
        if cfg['bag']:
            bag = Path(cfg['bag']).expanduser().resolve()
            if bag.exists():
                raise ConfigError(f'bag {bag} exists: a recording is never overwritten')
            recorder['output'] = str(bag)
        actions += _node('mcap_recorder', 'mcap_recorder', ns, recorder, cfg['log_level'],
                         False)
    if _flag(context, 'live_view'):
        spec = NODES['live_view']
        assert spec.config is not None
        view = node_parameters('live_view', [config_dir / spec.config, *extra])
        view['use_sim_time'] = sim_time
        actions += _node(spec.executable, spec.name, ns, view, cfg['log_level'], False)
    return actions


def _node(executable: str, name: str, ns: str, params: dict[str, Any], log_level: str,
          managed: bool, activate: bool = False, configure: bool = False) -> list[Any]:
    """A node action (a LifecycleNode with its configure and activate events)."""
    common = dict(package=PACKAGE, executable=executable, name=name, namespace=ns,
                  parameters=[params], output='screen', emulate_tty=False,
                  arguments=['--ros-args', '--log-level', log_level],
                  additional_env={'PYTHONUNBUFFERED': '1'})
    if not managed:
        return [Node(**common)]
    node = LifecycleNode(**common)
    out: list[Any] = [node]
    if activate:
        out.append(RegisterEventHandler(OnStateTransition(
            target_lifecycle_node=node, start_state='configuring', goal_state='inactive',
            handle_once=True,        # the first configure only: never after a re-configure
            entities=[EmitEvent(event=ChangeState(
                lifecycle_node_matcher=matches_action(node),
                transition_id=Transition.TRANSITION_ACTIVATE))])))
    if configure:
        out.append(EmitEvent(event=ChangeState(
            lifecycle_node_matcher=matches_action(node),
            transition_id=Transition.TRANSITION_CONFIGURE)))
    return out
