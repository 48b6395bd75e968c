"""The one ``main()`` every node uses (the Jazzy idiom, with the project's error handling).

``rclpy.init()``, build the node, spin it on the executor its ``executor`` parameter names;
Ctrl-C, SIGTERM and external shutdown end quietly; a bad configuration (a project error, or
rclpy's own parameter type/range refusal) prints one line and exits 2; the node is destroyed and
the context shut down in every case.

Shutdown order: rclpy's own signal handlers shut the context down from the signal, while a
callback may be running (the events executor then logs ``[FATAL] Exception in 'timers'
callback: Failed to publish: publisher's context is invalid``), and a KeyboardInterrupt raised
inside a callback can leave a process that never exits. So rclpy installs none here: SIGINT and
SIGTERM only note the request (:class:`StopRequest`), the spin loop ends at its next slice
(0.1 s), the executor is shut down (no callback runs any more), the nodes are destroyed (their
timers with them) and only then the context. A second signal while stopping raises
KeyboardInterrupt (the ordinary escape if something hangs).

Executors (``bench/bench_loop.py`` measures them): ``events`` is rclpy's C++ events executor
(``rclpy.experimental``), the default of the loop's nodes: it dispatches each message as it
arrives instead of rebuilding a wait set in Python; ``single`` is rclpy's
``SingleThreadedExecutor`` (what ``rclpy.spin`` uses), the default of the nodes outside the
loop (recorder, player, sweep: the events executor of rclpy 7.1.6 fails in the recorder's
serialized subscriptions with ``SystemError: null argument to internal routine``); ``multi`` a
``MultiThreadedExecutor`` with two threads.
"""
from __future__ import annotations

import faulthandler
import signal
import time
from types import FrameType
from typing import Any, Callable, Sequence

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.context import Context
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import (Executor, ExternalShutdownException, MultiThreadedExecutor,
                             SingleThreadedExecutor)
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from his_control.core.errors import ConfigError, HisControlError

EXECUTORS = ('events', 'single', 'multi')
#: The longest a process may take from the end of its spin to its exit (s).
TEARDOWN_S = 8.0
DEFAULT_EXECUTOR = 'events'
#: Longest wait inside one executor slice: how long a stop request waits at most.
SPIN_SLICE_S = 0.1
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: A second stop signal this soon after the first is the same request (s).
DUPLICATE_S = 2.0


class StopRequest:
    """SIGINT / SIGTERM handler that asks the spin loop to end (nothing else).

    Before the spin starts (the nodes are still being built) a signal raises
    KeyboardInterrupt, as Python's default SIGINT handler would. While spinning it only sets
    :attr:`requested`: Python runs a handler between any two bytecodes, i.e. possibly inside a
    callback, which must neither be interrupted nor find the context gone. A signal within
    :data:`DUPLICATE_S` of the first is the same request again and is ignored: Ctrl-C under
    ``ros2 launch`` reaches a node twice, from the terminal (the whole process group) and
    from launch, which passes it on. A signal after that raises KeyboardInterrupt (the way
    out when the stop hangs).
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.requested = False
        self.spinning = False
        self._clock = clock
        self._first: float | None = None
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        """Handle SIGINT and SIGTERM (main thread only; elsewhere a no-op)."""
        for sig in _STOP_SIGNALS:
            try:
                previous = signal.signal(sig, self)
            except ValueError:     # not the main thread: the caller handles signals
                return
            self._previous.setdefault(sig, previous)

    def restore(self) -> None:
        """Put the handlers back that were there before :meth:`install`."""
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        now = self._clock()
        self.requested = True
        if self._first is None:
            self._first = now
            if not self.spinning:
                raise KeyboardInterrupt
            return
        if now - self._first < DUPLICATE_S:
            return                      # the same stop request, delivered twice
        raise KeyboardInterrupt


def make_executor(kind: str, context: Context | None = None) -> Executor:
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


def spin_nodes(nodes: Sequence[Node], kind: str, stop: StopRequest | None = None) -> None:
    """Spin ``nodes`` together on one executor of ``kind`` until shutdown or ``stop``.

    In slices of :data:`SPIN_SLICE_S` on every executor (the events executor's spin() runs in
    C++ and never returns to Python), so a stop request ends it within one slice; the
    executor is shut down before this returns (no callback runs after it).
    """
    context = nodes[0].context
    executor = make_executor(kind, context)
    if stop is None:
        stop = StopRequest()
        stop.install()
    try:
        for node in nodes:
            executor.add_node(node)
        stop.spinning = True
        while context.ok() and not stop.requested:
            executor.spin_once(timeout_sec=SPIN_SLICE_S)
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
    which must agree, unless ``executor`` is given) until Ctrl-C or shutdown.

    For a process's ``main()`` only: from the end of the spin the process has ``TEARDOWN_S``
    to exit (faulthandler ends it after that, printing where each thread was)."""
    try:
        # No rclpy signal handlers: they shut the context down under a running callback.
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as exc:    # an unreadable --params-file or -p value
        print(f'{name}: cannot parse the ROS arguments: {_rcl_reason(exc)}', flush=True)
        raise SystemExit(2) from None
    stop = StopRequest()
    nodes: list[Node] = []
    try:
        stop.install()
        for factory in factories:
            nodes.append(factory())
        kinds = {declare_executor(node, default_executor) for node in nodes}
        if executor is None and len(kinds) > 1:
            raise ConfigError(f'executor: the nodes ask for {", ".join(sorted(kinds))}; '
                              'one process spins one executor')
        kind = kinds.pop() if executor is None else executor
        stop.install()   # again: a node may have put its own handler in (the recorder)
        spin_nodes(nodes, kind, stop)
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
        # A teardown that hangs (seen once in a Fast DDS participant's destruction under
        # load) must not leave the process running: past TEARDOWN_S faulthandler's own
        # thread (it needs no GIL) prints where every thread is and exits the process.
        faulthandler.dump_traceback_later(TEARDOWN_S, exit=True)
        # Nothing spins any more: stop the nodes' own threads (a node with one has
        # ``stop()``: the player's replay), destroy the nodes (timers, publishers) while the
        # context is still valid, then shut it down.
        for node in nodes:
            stop_work = getattr(node, 'stop', None)
            if callable(stop_work):
                stop_work()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()
        if stop.requested:
            # The process exits now. A copy of the stop signal may still be on its way
            # (launch passes Ctrl-C on after the terminal's): Python resets its handlers to
            # the default action while it finalizes, and SIGINT would then end a clean exit
            # as "killed by SIGINT" (-2). Ignored from here; a hang is ended by faulthandler.
            for sig in _STOP_SIGNALS:
                signal.signal(sig, signal.SIG_IGN)
