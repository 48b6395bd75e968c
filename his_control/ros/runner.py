"""The one ``main()`` every node uses (the Jazzy idiom, with the project's error handling).

``rclpy.init()``, build the node, spin it on the executor its ``executor`` parameter names;
Ctrl-C and external shutdown end quietly; a bad configuration (a project error, or rclpy's own
parameter type/range refusal) prints one line and exits 2; the node is destroyed and the
context shut down in every case.

Executors (``bench/bench_loop.py`` measures them): ``events`` is rclpy's C++ events executor
(``rclpy.experimental``), the default: it dispatches each message as it arrives instead of
rebuilding a wait set in Python; ``single`` is rclpy's ``SingleThreadedExecutor`` (what
``rclpy.spin`` uses); ``multi`` a ``MultiThreadedExecutor`` with two threads.
"""
from __future__ import annotations

from typing import Callable, Sequence

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import (Executor, ExternalShutdownException, MultiThreadedExecutor,
                             SingleThreadedExecutor)
from rclpy.node import Node

from his_control.core.errors import ConfigError, HisControlError

EXECUTORS = ('events', 'single', 'multi')
DEFAULT_EXECUTOR = 'single'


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


def declare_executor(node: Node) -> str:
    """Declare the read-only ``executor`` parameter on ``node``; its checked value."""
    if not node.has_parameter('executor'):
        node.declare_parameter('executor', DEFAULT_EXECUTOR, ParameterDescriptor(
            type=ParameterType.PARAMETER_STRING, read_only=True,
            description='executor the process spins (set at start)',
            additional_constraints='one of: ' + ', '.join(EXECUTORS)))
    kind = node.get_parameter('executor').value
    if kind not in EXECUTORS:
        raise ConfigError(f'executor={kind!r}: must be one of {", ".join(EXECUTORS)}')
    return str(kind)


def spin_nodes(nodes: Sequence[Node], kind: str) -> None:
    """Spin ``nodes`` together on one executor of ``kind`` until shutdown."""
    executor = make_executor(kind, nodes[0].context)
    try:
        for node in nodes:
            executor.add_node(node)
        executor.spin()
    finally:
        executor.shutdown()


def run_node(name: str, factory: Callable[[], Node], args: list[str] | None = None) -> None:
    """Run the node ``factory()`` builds until Ctrl-C or shutdown."""
    run_nodes(name, [factory], args)


def run_nodes(name: str, factories: Sequence[Callable[[], Node]],
              args: list[str] | None = None, executor: str | None = None) -> None:
    """Build every node, then spin them on one executor (the first node's ``executor``
    parameter, unless ``executor`` is given) until Ctrl-C or shutdown."""
    rclpy.init(args=args)
    nodes: list[Node] = []
    try:
        for factory in factories:
            nodes.append(factory())
        kind = declare_executor(nodes[0]) if executor is None else executor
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
