"""The one ``main()`` every node uses (the Jazzy idiom, with the project's error handling).

``rclpy.init()``, build the node, spin it on the executor its ``executor`` parameter names;
Ctrl-C and external shutdown end quietly; a bad configuration (a project error, or rclpy's own
parameter type/range refusal) prints one line and exits 2; the node is destroyed and the
context shut down in every case.

Executors (``bench/bench_loop.py`` measures them): ``events`` is rclpy's C++ events executor
(``rclpy.experimental``), the default of the loop's nodes: it dispatches each message as it
arrives instead of rebuilding a wait set in Python; ``single`` is rclpy's
``SingleThreadedExecutor`` (what ``rclpy.spin`` uses), the default of the nodes outside the
loop (recorder, player, sweep: the events executor of rclpy 7.1.6 fails in the recorder's
serialized subscriptions with ``SystemError: null argument to internal routine``); ``multi`` a
``MultiThreadedExecutor`` with two threads.
"""
from __future__ import annotations

from typing import Callable, Sequence

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import (Executor, ExternalShutdownException, MultiThreadedExecutor,
                             SingleThreadedExecutor)
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from his_control.core.errors import ConfigError, HisControlError

EXECUTORS = ('events', 'single', 'multi')
DEFAULT_EXECUTOR = 'events'


def make_executor(kind: str, context: object | None = None) -> Executor:
    """The executor ``kind`` names (one of :data:`EXECUTORS`); ConfigError otherwise."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    if kind == 'multi':
        return MultiThreadedExecutor(num_threads=2, context=context)
    raise ConfigError(f'executor={kind!r}: must be one of {", ".join(EXECUTORS)}')


def declare_executor(node: Node, default: str = DEFAULT_EXECUTOR) -> str:
    """Declare the read-only ``executor`` parameter on ``node``; its checked value."""
    if not node.has_parameter('executor'):
        node.declare_parameter('executor', default, ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING, read_only=True,
            description='executor the process spins (set at start)',
            additional_constraints='one of: ' + ', '.join(EXECUTORS)))
    kind = node.get_parameter('executor').value
    if kind not in EXECUTORS:
        raise ConfigError(f'executor={kind!r}: must be one of {", ".join(EXECUTORS)}')
    return str(kind)


def spin_nodes(nodes: Sequence[Node], kind: str) -> None:
    """Spin ``nodes`` together on one executor of ``kind`` until shutdown."""
    context = nodes[0].context
    executor = make_executor(kind, context)
    try:
        for node in nodes:
            executor.add_node(node)
        if kind == 'events':
            # Its spin() runs in C++ and never lets Python's SIGINT handler run: spin in
            # slices, so Ctrl-C (KeyboardInterrupt) and shutdown end it.
            while context.ok():
                executor.spin_once(timeout_sec=0.1)
        else:
            executor.spin()
    finally:
        executor.shutdown()


def _rcl_reason(exc: Exception) -> str:
    """rcl's message without its source locations ('..., at /project/src/x.c:1')."""
    text = str(exc).replace('failed to initialize rcl: ', '')
    return text.split(', at /')[0].strip()


def run_node(name: str, factory: Callable[[], Node], args: list[str] | None = None,
             default_executor: str = DEFAULT_EXECUTOR) -> None:
    """Run the node ``factory()`` builds until Ctrl-C or shutdown."""
    run_nodes(name, [factory], args, default_executor=default_executor)


def run_nodes(name: str, factories: Sequence[Callable[[], Node]],
              args: list[str] | None = None, executor: str | None = None,
              default_executor: str = DEFAULT_EXECUTOR) -> None:
    """Build every node, then spin them on one executor (the nodes' ``executor`` parameter,
    which must agree, unless ``executor`` is given) until Ctrl-C or shutdown."""
    try:
        rclpy.init(args=args)
    except _rclpy.RCLError as exc:    # an unreadable --params-file or -p value
        print(f'{name}: cannot parse the ROS arguments: {_rcl_reason(exc)}', flush=True)
        raise SystemExit(2) from None
    nodes: list[Node] = []
    try:
        for factory in factories:
            nodes.append(factory())
        kinds = {declare_executor(node, default_executor) for node in nodes}
        if executor is None and len(kinds) > 1:
            raise ConfigError(f'executor: the nodes ask for {", ".join(sorted(kinds))}; '
                              'one process spins one executor')
        kind = kinds.pop() if executor is None else executor
        spin_nodes(nodes, kind)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (HisControlError, InvalidParameterTypeException,
            InvalidParameterValueException) as exc:
        print(f'{name}: {exc}', flush=True)
        raise SystemExit(2) from None
    except Exception:
        # Ctrl-C shuts the context down from the signal handler: a callback running at that
        # moment fails to publish. That is the shutdown, not an error.
        if rclpy.ok():
            raise
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
