"""The one description of the node graph: each node's name, executable, config file and fixed
parameters, the loop's five nodes, and the parameters that put a graph on the rig's clock.

Everything that starts nodes as processes (``his_experiment``, ``control_loop``, the soak and
loop benchmarks, the end-to-end tests) starts them from here, so a node is configured the same
way everywhere::

    with Graph(domain, logs) as graph:
        start_loop(graph, common=SIM_TIME, rig=lockstep_rig(timeout_s=0.1),
                   params={'lqr_controller': {'autostart': True, 'mode': 'active'}})

Pure: no ROS import (a launch file can read it too).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Protocol, Sequence

from his_control.resources import config_path


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: started as ``executable`` under ``name``."""

    name: str
    executable: str
    #: its parameter file under config/ (node-keyed), or None
    config: str | None
    #: parameters that make this node what it is (e.g. a driver's side)
    params: Mapping[str, object] = field(default_factory=dict)
    #: a managed (lifecycle) node: configured and activated by transitions
    managed: bool = False

    def config_file(self) -> Path | None:
        """Its parameter file (resolved as :func:`his_control.resources.config_path` does)."""
        return None if self.config is None else config_path(self.config)


NODES: dict[str, NodeSpec] = {spec.name: spec for spec in (
    NodeSpec('sim_rig', 'sim_rig', 'sim_rig.yaml'),
    NodeSpec('lvdt_left', 'lvdt_driver', 'lvdt_driver.yaml', {'side': 'left'}),
    NodeSpec('lvdt_right', 'lvdt_driver', 'lvdt_driver.yaml', {'side': 'right'}),
    NodeSpec('roll_estimator', 'roll_estimator', 'roll_estimator.yaml'),
    NodeSpec('lqr_controller', 'lqr_controller', 'lqr_controller.yaml', managed=True),
    NodeSpec('fvi_sweep', 'fvi_sweep', 'fvi_sweep.yaml', managed=True),
    NodeSpec('motor_drive', 'motor_drive', 'motor_drive.yaml',   # the real rig only
             managed=True),
    NodeSpec('pressure_sensors', 'pressure_sensors', 'pressure_sensors.yaml'),   # real rig
    NodeSpec('roll_actuator', 'roll_actuator', 'roll_actuator.yaml',   # the real rig only
             managed=True),
    NodeSpec('mcap_recorder', 'mcap_recorder', None),
    NodeSpec('bag_player', 'bag_player', None),
    NodeSpec('live_view', 'live_view', 'live_view.yaml'),   # Foxglove / Lichtblick
)}

#: The closed loop: the rig (or on the real rig, the hardware drivers), the two LVDT drivers,
#: the estimator and the controller, in start order.
LOOP: tuple[str, ...] = ('sim_rig', 'lvdt_left', 'lvdt_right', 'roll_estimator',
                         'lqr_controller')

#: The closed loop through the hardware drivers: the LVDT drivers read an IIO ADC and
#: ``motor_drive`` drives the motor over CAN; with ``sim_rig`` in devices mode
#: (:func:`rig_devices`) the devices are simulated beneath them.
HARDWARE_LOOP: tuple[str, ...] = ('sim_rig', 'lvdt_left', 'lvdt_right', 'roll_estimator',
                                  'lqr_controller', 'motor_drive')

#: The hardware rig's graph (what ``his_experiment --rig hardware`` and
#: ``hardware_rig.launch.py`` start), in start order: the drivers, the estimator and the
#: controller.
HARDWARE_NODES: tuple[str, ...] = ('lvdt_left', 'lvdt_right', 'motor_drive',
                                   'pressure_sensors', 'roll_actuator', 'roll_estimator',
                                   'lqr_controller')
#: The hardware rig's own settings for those nodes (the LVDT drivers on the ADC, ...), given
#: after each node's own file and before the operator's parameter files.
HARDWARE_FILE = 'rig_hardware.yaml'

#: Each rig's graph: its nodes in start order and the files given after each node's own.
RIG_GRAPHS: Mapping[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    'sim': (LOOP, ()),
    'hardware': (HARDWARE_NODES, (HARDWARE_FILE,)),
}

#: The topics a run records on each rig (the main job's stages, a launch with record:=true).
RECORDED_TOPICS: Mapping[str, tuple[str, ...]] = {
    'sim': ('sim/truth', 'actuator/state', 'actuator/speed_cmd', 'his/pressure/p1',
            'his/pressure/p2', 'lvdt/left/raw', 'lvdt/right/raw', 'lvdt/left/displacement',
            'lvdt/right/displacement', 'roll/measured', 'roll/estimate',
            'disturbance/roll_moment', 'fvi/progress', '/diagnostics', '/parameter_events'),
    'hardware': ('actuator/state', 'actuator/speed_cmd', 'his/pressure/p1', 'his/pressure/p2',
                 'lvdt/left/raw', 'lvdt/right/raw', 'lvdt/left/displacement',
                 'lvdt/right/displacement', 'roll/measured', 'roll/estimate',
                 'disturbance/roll_moment', 'disturbance/measured', 'fvi/progress',
                 '/diagnostics', '/parameter_events'),
}

#: Every node but the rig on the rig's clock (``/clock``).
SIM_TIME: Mapping[str, object] = {'use_sim_time': True}


def lockstep_rig(timeout_s: float, real_time_factor: float = 1.0) -> dict[str, object]:
    """``sim_rig`` publishing ``/clock`` and waiting for each sample's command (at most
    ``timeout_s`` of real time), at most ``real_time_factor`` times real time."""
    return {'publish_clock': True, 'lockstep': True, 'real_time_factor': real_time_factor,
            'lockstep_timeout_s': timeout_s}


def rig_devices(iio_dir: str | Path, can_port: int) -> dict[str, object]:
    """``sim_rig`` simulating its devices: the IIO folder ``iio_dir`` and the CAN hub it
    starts on 127.0.0.1:``can_port``."""
    return {'devices.enabled': True, 'devices.iio_dir': str(iio_dir),
            'devices.can_port': int(can_port), 'devices.start_hub': True}


def driver_params(iio_device_dir: str | Path, can_port: int, can_host: str = '127.0.0.1',
                  lockstep: bool = False) -> dict[str, dict[str, object]]:
    """The hardware drivers on the (simulated) devices: each LVDT driver on its IIO ADC
    channel of ``iio_device_dir``, ``motor_drive`` on the socketcand CAN bus at
    ``can_host:can_port`` and enabled at start. ``lockstep``: the drive is sent a command
    only when one comes (no keep-alive), so a lock-stepped rig steps once per command, and
    the supervision both ways (the drive's heartbeat 2 s, its feedback PDOs 1 s, the host's
    heartbeat at the drive 2 s; wall time) allows for a simulated drive in a process shared
    with the physics and for processes stalled on a loaded machine."""
    device = str(iio_device_dir)
    return {
        'lvdt_left': {'backend': 'iio', 'iio.device_dir': device, 'iio.channel': 0},
        'lvdt_right': {'backend': 'iio', 'iio.device_dir': device, 'iio.channel': 1},
        'motor_drive': {'backend': 'canopen', 'autostart': True,
                        'canopen.interface': 'socketcand', 'canopen.host': can_host,
                        'canopen.port': int(can_port), 'canopen.channel': 'can0',
                        **({'resend_period_s': 0.0, 'canopen.heartbeat_timeout_s': 2.0,
                            'canopen.pdo_timeout_s': 1.0,
                            'canopen.host_heartbeat_timeout_ms': 2000} if lockstep else {})},
    }


def free_tcp_port(host: str = '127.0.0.1') -> int:
    """A TCP port free on ``host`` now (bound and released: for a hub started next)."""
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def param_text(value: object) -> str:
    """A ``-p name:=value`` value: rcl parses it as YAML, so strings are quoted."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    return repr(value)


class _Graph(Protocol):
    def start(self, exe: str, name: str | None = None,
              params_files: Sequence[str | Path] = (),
              params: Mapping[str, object] | None = None,
              remaps: Mapping[str, str] | None = None,
              namespace: str | None = None, nice: int = 0) -> Any: ...


def start_node(graph: _Graph, name: str, params: Mapping[str, object] | None = None,
               params_files: Sequence[str | Path] = (),
               remaps: Mapping[str, str] | None = None, nice: int = 0) -> Any:
    """Start the node ``name`` of :data:`NODES` on ``graph``: its config file, then
    ``params_files``, its fixed parameters, then ``params`` (``nice``: a lower CPU
    priority); the graph's process handle."""
    spec = NODES[name]
    own = spec.config_file()
    return graph.start(spec.executable, name=None if spec.name == spec.executable else spec.name,
                       params_files=[*([own] if own is not None else []), *params_files],
                       params={**spec.params, **(params or {})}, remaps=remaps, nice=nice)


def start_loop(graph: _Graph, common: Mapping[str, object] | None = None,
               rig: Mapping[str, object] | None = None,
               params: Mapping[str, Mapping[str, object]] | None = None,
               names: Sequence[str] = LOOP,
               params_files: Sequence[str | Path] = (), nice: int = 0) -> dict[str, Any]:
    """Start ``names`` (default the whole loop) in order; {name: process handle}.

    ``common`` goes to every node but ``sim_rig`` (e.g. :data:`SIM_TIME`), ``rig`` to
    ``sim_rig`` only (e.g. :func:`lockstep_rig`), ``params[name]`` to that node last;
    ``params_files`` (node-keyed YAML) after each node's own file; ``nice`` to every one.
    """
    unknown = [n for n in names if n not in NODES]
    if unknown:
        raise KeyError(f'not a node of the graph: {", ".join(unknown)}')
    procs = {}
    for name in names:
        base = rig if name == 'sim_rig' else common
        procs[name] = start_node(graph, name, params={**(base or {}),
                                                      **((params or {}).get(name) or {})},
                                 params_files=params_files, nice=nice)
    return procs
