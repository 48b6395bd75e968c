"""The hardware rig's stand-in for a job in hardware mode: simulated devices and an operator.

:func:`start_devices` starts ``sim_rig`` in devices mode (a simulated CiA 402 drive on a CAN
hub on 127.0.0.1, an IIO folder with the LVDT, load-cell and pressure channels and the roll
actuator's DAC) and writes the parameter file that points the hardware drivers at those
devices (what a rig's own ``--params-file`` does on the real rig).

:class:`SimulatedOperator` is the person at the rig: it follows the job's requests (the status
``his_experiment: operator`` on ``/diagnostics``) and does with the simulated rig what the
person does with the real one: ``rest`` resets the rig (the load taken off), ``hold`` lifts
the frame to the release angle and holds it (a release drop with a long hold), ``drop`` drops
the load (a step of roll moment), ``release`` lets go of the held frame. Each request is
carried out once.
"""
from __future__ import annotations

import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import rclpy

import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_srvs.srv import Trigger

from his_control.domains import claim_domain
from his_control.orchestration.description import (driver_params, free_tcp_port, lockstep_rig,
                                                   rig_devices, start_node)
from his_control.orchestration.graph import Graph
from his_control.orchestration.harness import GraphProbe
from his_control.orchestration.rigs import OPERATOR_STATUS

#: The release angle is held this long at most (the operator lets go earlier, when asked).
HOLD_S = 60.0


def start_devices(graph: Graph, folder: Path, rtf: float) -> tuple[Any, Path]:
    """``sim_rig`` simulating the rig's devices (lock step at most ``rtf`` x real time), and
    the drivers' parameter file for them (in ``folder``); the process and the file."""
    port = free_tcp_port()
    iio = folder / 'iio'
    proc = start_node(graph, 'sim_rig', params={**lockstep_rig(2.0, rtf),
                                                **rig_devices(iio, port),
                                                'executor': 'single'})
    device = str(iio / 'iio:device0')
    nodes: dict[str, dict[str, object]] = dict(driver_params(device, port, lockstep=True))
    nodes['roll_actuator'] = {'autostart': True, 'dac.device_dir': device,
                              'load_cell.device_dir': device}
    # The simulated pressure channels hold still at rest: not a stuck sensor.
    nodes['pressure_sensors'] = {'iio.device_dir': device, 'stuck_time_s': 3600.0}
    path = folder / 'simulated_devices.yaml'
    path.write_text(yaml.safe_dump({name: {'ros__parameters': values}
                                    for name, values in nodes.items()}, sort_keys=False))
    return proc, path


class SimulatedOperator:
    """Carries out the job's requests on the simulated rig (module doc), in its own thread."""

    def __init__(self, ctx: Context) -> None:
        self.node = Node('simulated_operator', context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.services = {name: self.node.create_client(Trigger, f'sim_rig/{name}')
                         for name in ('reset', 'drop_test', 'let_go')}
        self.params = AsyncParameterClient(self.node, 'sim_rig')
        self.done: list[tuple[str, str]] = []       # (request, stage) carried out
        self.answers: list[str] = []
        self._seen: set[tuple[str, str]] = set()
        self._todo: list[tuple[str, str]] = []
        self._settings: list[dict[str, object]] = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name != OPERATOR_STATUS:
                continue
            values = {kv.key: kv.value for kv in status.values}
            key = (values.get('request', 'none'), values.get('stage', ''))
            if key[0] != 'none' and key not in self._seen:
                self._seen.add(key)
                self._todo.append(key)

    def _call(self, name: str) -> None:
        future = self.services[name].call_async(Trigger.Request())
        while not future.done() and not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)
        if future.done():
            self.answers.append(f'{name}: {future.result().message}')

    def _set(self, values: dict[str, object]) -> None:
        future = self.params.set_parameters([Parameter(k, value=v) for k, v in values.items()])
        while not future.done() and not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def _act(self, request: str) -> None:
        if request == 'rest':
            self._set({'drop.mode': 'step'})
            self._call('reset')
        elif request == 'hold':
            self._set({'drop.mode': 'release', 'drop.hold_s': HOLD_S})
            self._call('reset')
            self._call('drop_test')
        elif request == 'drop':
            self._set({'drop.mode': 'step'})
            self._call('drop_test')
        elif request == 'release':
            self._call('let_go')

    def set_rig(self, values: dict[str, object]) -> None:
        """Set parameters of ``sim_rig`` from the operator's thread (e.g. a device fault
        injected: ``{'device_faults.drive': 'fault'}``)."""
        self._settings.append(dict(values))

    def _run(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)
            while self._settings and not self._stop.is_set():
                self._set(self._settings.pop(0))
            while self._todo and not self._stop.is_set():
                request, stage = self._todo.pop(0)
                if not all(c.service_is_ready() for c in self.services.values()):
                    self._todo.insert(0, (request, stage))
                    break
                self._act(request)
                self.done.append((request, stage))

    def close(self) -> None:
        """Stop the thread, destroy the node."""
        self._stop.set()
        self._thread.join(timeout=10.0)
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()


@contextmanager
def simulated_rig(folder: Path, rtf: float) -> Iterator[tuple[int, Path, SimulatedOperator]]:
    """The simulated devices (serving, in ``folder``) and the simulated operator, on a domain
    claimed for them: (domain id, the drivers' parameter file, the operator). A job run
    meanwhile joins that domain with ``--domain`` and ``HIS_CONTROL_DOMAIN_HELD`` set to it.
    Everything is stopped at the end."""
    with claim_domain() as claim:
        domain = claim.domain_id
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain)
        operator = None
        try:
            with Graph(domain, folder / 'device_logs') as graph:
                _, params = start_devices(graph, folder, rtf)
                probe = GraphProbe(ctx, graph, 'device_probe', param_nodes=())
                try:
                    probe.wait('sim_rig serving its devices', lambda: probe.value(
                        'sim_rig: rig', 'devices') == 'can+iio', 60.0)
                finally:
                    probe.close()       # not spun while a job runs: not a node to be asked
                operator = SimulatedOperator(ctx)
                yield domain, params, operator
                graph.check_alive()
        finally:
            if operator is not None:
                operator.close()
            rclpy.try_shutdown(context=ctx)
