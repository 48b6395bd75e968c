"""Every lifecycle request in every state, for the managed nodes: they survive and answer.

rclpy 7.1.6 raises ``Transition is not registered`` out of the ``~/change_state`` callback (and
``trigger_*``) for a transition the current state does not have, and the executor dies with
the node (ros2/rclpy#1209). Here every transition id (the valid ones, the intermediate ones,
unknown ones) and every label goes through the service, as ``ros2 lifecycle set`` / launch /
``ros2 service call`` send it, in each primary state; and every ``trigger_*`` is called in
each state. A request the state has is taken (success=true, the ROS state machine's target
state); any other is refused (success=false, the state unchanged, the node still answering).
"""
from __future__ import annotations

import itertools
import uuid
from pathlib import Path
from typing import Any

import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from his_control.ros.fvi_sweep import FviSweepNode  # noqa: E402
from his_control.ros.lifecycle import ManagedNode  # noqa: E402
from his_control.ros.lqr_controller import LqrControllerNode  # noqa: E402
from his_control.ros.motor_drive import MotorDriveNode  # noqa: E402
from his_control.ros.roll_actuator import RollActuatorNode  # noqa: E402
from his_control.ros.runner import make_executor  # noqa: E402
from his_control.sim.iio_device import (DRIVE_ENABLE, MOTOR_COUNTER,  # noqa: E402
                                        SPEED_COMMAND, rig_device)

#: The ROS 2 managed-node state machine (design.ros2.org/articles/node_lifecycle.html):
#: the transitions each primary state has, id -> the state it ends in.
VALID = {
    'unconfigured': {Transition.TRANSITION_CONFIGURE: 'inactive',
                     Transition.TRANSITION_UNCONFIGURED_SHUTDOWN: 'finalized'},
    'inactive': {Transition.TRANSITION_CLEANUP: 'unconfigured',
                 Transition.TRANSITION_ACTIVATE: 'active',
                 Transition.TRANSITION_INACTIVE_SHUTDOWN: 'finalized'},
    'active': {Transition.TRANSITION_DEACTIVATE: 'inactive',
               Transition.TRANSITION_ACTIVE_SHUTDOWN: 'finalized'},
    'finalized': {},
}
#: The same by label (``ros2 lifecycle set NODE LABEL`` sends the label).
VALID_LABELS = {
    'unconfigured': {'configure': 'inactive', 'shutdown': 'finalized'},
    'inactive': {'cleanup': 'unconfigured', 'activate': 'active', 'shutdown': 'finalized'},
    'active': {'deactivate': 'inactive', 'shutdown': 'finalized'},
    'finalized': {},
}
#: Every id lifecycle_msgs defines, and some it does not (Transition.id is a uint8).
ALL_IDS = sorted({getattr(Transition, k) for k in dir(Transition)
                  if k.startswith('TRANSITION_')} | {9, 13, 63, 100, 200, 255})
ALL_LABELS = ['configure', 'cleanup', 'activate', 'deactivate', 'shutdown', 'create',
              'destroy', 'transition_success', 'transition_failure', 'transition_error',
              'unconfigured_shutdown', 'bogus']
#: How a node is brought from 'unconfigured' to each state (transition ids, in order).
PATH = {'unconfigured': [], 'inactive': [Transition.TRANSITION_CONFIGURE],
        'active': [Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE],
        'finalized': [Transition.TRANSITION_UNCONFIGURED_SHUTDOWN]}
#: Each trigger_* method: the states it applies in, and where it ends.
TRIGGERS = {'trigger_configure': {'unconfigured': 'inactive'},
            'trigger_cleanup': {'inactive': 'unconfigured'},
            'trigger_activate': {'inactive': 'active'},
            'trigger_deactivate': {'active': 'inactive'},
            'trigger_shutdown': {'unconfigured': 'finalized', 'inactive': 'finalized',
                                 'active': 'finalized'}}


class Requests:
    """Sends lifecycle requests to nodes in namespaces, through their services."""

    def __init__(self, ctx: Any, executor: Any) -> None:
        self.node = rclpy.create_node('lifecycle_probe', context=ctx)
        executor.add_node(self.node)
        self.executor = executor
        self._clients: dict[tuple[str, str], Any] = {}

    def _call(self, fqn: str, srv: str, cls: Any, req: Any) -> Any:
        key = (fqn, srv)
        if key not in self._clients:
            self._clients[key] = self.node.create_client(cls, f'{fqn}/{srv}')
        client = self._clients[key]
        # Bounds on events (discovery of a node just made, its answer), not speed limits: a
        # fresh-clone suite run once waited over 10 s for a service of a new node to match.
        assert spin_until(self.executor, client.service_is_ready, 60.0), f'{fqn}/{srv}'
        future = client.call_async(req)
        assert spin_until(self.executor, future.done, 30.0), f'{fqn}/{srv}: no answer'
        return future.result()

    def change(self, fqn: str, transition: int | str) -> bool:
        req = ChangeState.Request()
        if isinstance(transition, str):
            req.transition.label = transition
        else:
            req.transition.id = transition
        return bool(self._call(fqn, 'change_state', ChangeState, req).success)

    def state(self, fqn: str) -> str:
        return str(self._call(fqn, 'get_state', GetState, GetState.Request())
                   .current_state.label)


def _lqr(ctx: Any, ns: str, tmp_path: Path) -> ManagedNode:
    return LqrControllerNode(context=ctx, namespace=ns)


def _fvi(ctx: Any, ns: str, tmp_path: Path) -> ManagedNode:
    return FviSweepNode(context=ctx, namespace=ns, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path / 'fvi'))])


def _roll(ctx: Any, ns: str, tmp_path: Path) -> ManagedNode:
    dev = rig_device(tmp_path / ns.strip('/'))     # its simulated DAC and load cell
    return RollActuatorNode(context=ctx, namespace=ns, parameter_overrides=[
        Parameter('dac.device_dir', value=str(dev.dir)),
        Parameter('load_cell.device_dir', value=str(dev.dir))])


def _motor(ctx: Any, ns: str, tmp_path: Path) -> ManagedNode:
    # The analog backend on a simulated sysfs: its lifecycle is the node's, the backend's
    # own faults are test_motor_drive_node's (the CANopen one too).
    dev = rig_device(tmp_path / ns.strip('/'))
    return MotorDriveNode(context=ctx, namespace=ns, parameter_overrides=[
        Parameter(k, value=v) for k, v in {
            'backend': 'analog', 'analog.dac_device_dir': str(dev.dir),
            'analog.dac_channel': SPEED_COMMAND,
            'analog.counter_path': str(dev.counter_file(MOTOR_COUNTER)),
            'analog.enable_path': str(dev.gpio_file(DRIVE_ENABLE))}.items()])


NODES = {'lqr_controller': _lqr, 'fvi_sweep': _fvi, 'roll_actuator': _roll,
         'motor_drive': _motor}


class Fleet:
    """Fresh nodes, each in its own namespace, brought to a state through the service."""

    def __init__(self, ctx: Any, executor: Any, tmp_path: Path, kind: str) -> None:
        self.ctx, self.executor, self.tmp_path, self.kind = ctx, executor, tmp_path, kind
        self.requests = Requests(ctx, executor)
        self._count = itertools.count()
        # Names no other test used: a node of an earlier test (its endpoints heard until
        # its participant's lease ends) never answers for this one.
        self.prefix = f'n{uuid.uuid4().hex[:8]}_'

    def node_in(self, state: str) -> tuple[ManagedNode, str]:
        node = NODES[self.kind](self.ctx, f'/{self.prefix}{next(self._count)}',
                                self.tmp_path)
        self.executor.add_node(node)
        fqn = node.get_fully_qualified_name()
        for transition in PATH[state]:
            assert self.requests.change(fqn, transition), (state, transition)
        assert self.requests.state(fqn) == state
        return node, fqn

    def drop(self, node: ManagedNode) -> None:
        self.executor.remove_node(node)
        node.destroy_node()


@pytest.fixture(params=list(NODES))
def fleet(request: Any, ros_context: Any, executor: Any, tmp_path: Path) -> Fleet:
    return Fleet(ros_context, executor, tmp_path, request.param)


@pytest.mark.parametrize('state', list(VALID))
def test_every_transition_id_in_every_state(fleet: Fleet, state: str) -> None:
    node, fqn = fleet.node_in(state)
    refused = [t for t in ALL_IDS if t not in VALID[state]]
    for transition in refused:
        assert fleet.requests.change(fqn, transition) is False, transition
        assert fleet.requests.state(fqn) == state, transition
    assert node.lifecycle_state == state
    fleet.drop(node)
    for transition, target in VALID[state].items():
        node, fqn = fleet.node_in(state)
        assert fleet.requests.change(fqn, transition) is True, transition
        assert fleet.requests.state(fqn) == target
        # And it still refuses what its new state does not have.
        invalid = next(t for t in ALL_IDS if t not in VALID[target])
        assert fleet.requests.change(fqn, invalid) is False
        assert fleet.requests.state(fqn) == target
        fleet.drop(node)


@pytest.mark.parametrize('state', list(VALID))
def test_every_transition_label_in_every_state(fleet: Fleet, state: str) -> None:
    node, fqn = fleet.node_in(state)
    for label in ALL_LABELS:
        if label not in VALID_LABELS[state]:
            assert fleet.requests.change(fqn, label) is False, label
            assert fleet.requests.state(fqn) == state, label
    fleet.drop(node)
    for label, target in VALID_LABELS[state].items():
        node, fqn = fleet.node_in(state)
        assert fleet.requests.change(fqn, label) is True, label
        assert fleet.requests.state(fqn) == target
        fleet.drop(node)


@pytest.mark.parametrize('state', list(VALID))
def test_every_trigger_in_every_state(fleet: Fleet, state: str) -> None:
    node, fqn = fleet.node_in(state)
    for name, targets in TRIGGERS.items():
        if state not in targets:
            assert getattr(node, name)() == TransitionCallbackReturn.FAILURE, name
            assert node.lifecycle_state == state, name
    assert fleet.requests.state(fqn) == state     # and it still answers
    fleet.drop(node)
    for name, targets in TRIGGERS.items():
        if state in targets:
            node, fqn = fleet.node_in(state)
            assert getattr(node, name)() == TransitionCallbackReturn.SUCCESS, name
            assert fleet.requests.state(fqn) == targets[state]
            fleet.drop(node)


@pytest.mark.parametrize('kind', list(NODES))
def test_refused_requests_on_the_events_executor(ros_context: Any, tmp_path: Path,
                                                 kind: str) -> None:
    """The default executor of lqr_controller (rclpy's C++ events executor) calls the
    replaced service callback too: configure while active is refused, the node lives."""
    executor = make_executor('events', ros_context)
    node = NODES[kind](ros_context, '/ev', tmp_path)
    executor.add_node(node)
    try:
        requests = Requests(ros_context, executor)
        fqn = node.get_fully_qualified_name()
        assert requests.change(fqn, Transition.TRANSITION_ACTIVATE) is False
        assert requests.change(fqn, Transition.TRANSITION_CONFIGURE) is True
        assert requests.change(fqn, Transition.TRANSITION_ACTIVATE) is True
        assert requests.change(fqn, Transition.TRANSITION_CONFIGURE) is False
        assert requests.change(fqn, 'cleanup') is False
        assert requests.state(fqn) == 'active'
        assert requests.change(fqn, Transition.TRANSITION_DEACTIVATE) is True
        assert requests.state(fqn) == 'inactive'
    finally:
        for n in list(executor.get_nodes()):
            executor.remove_node(n)
            n.destroy_node()
        executor.shutdown()


def test_a_refused_request_leaves_a_running_sweep_running(ros_context: Any, executor: Any,
                                                          tmp_path: Path) -> None:
    """Configure or activate sent to an active sweep neither kills it nor stops its session
    (the old node died: the moment stepped to zero without the ramp, nothing written)."""
    node = _fvi(ros_context, '/run', tmp_path)
    executor.add_node(node)
    requests = Requests(ros_context, executor)
    fqn = node.get_fully_qualified_name()
    assert requests.change(fqn, Transition.TRANSITION_CONFIGURE)
    assert requests.change(fqn, Transition.TRANSITION_ACTIVATE)
    session = node.session
    assert session is not None and session.state in ('idle', 'waiting')
    for transition in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE,
                       Transition.TRANSITION_CLEANUP, Transition.TRANSITION_ON_ACTIVATE_SUCCESS):
        assert requests.change(fqn, transition) is False
    assert node.session is session and session.state in ('idle', 'waiting')
    assert node.lifecycle_state == 'active' and node._timer is not None
