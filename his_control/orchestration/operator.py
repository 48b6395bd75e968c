"""The node a job uses to drive a running graph: services, parameters, waiting with a reason.

Used by ``his_experiment`` and the reference-bag tool. Every wait checks that the graph's
processes are still alive, so a crashed node ends the job with its log instead of a timeout.
"""
from __future__ import annotations

import signal
import time
from types import FrameType
from typing import Any, Callable

from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_srvs.srv import Trigger

from his_control.orchestration.graph import Graph


class StageError(RuntimeError):
    """A stage of a job failed; the message says which and why."""


class WaitTimeout(StageError):
    """A wait ran out of time (what it waited for never came)."""


#: How often a parameter change is sent before its wait gives up.
SET_TRIES = 3


class Interrupt:
    """Ctrl-C for a job, raised as KeyboardInterrupt at a safe point.

    Installed as the SIGINT handler (:meth:`install`), it notes a Ctrl-C that comes while a
    :meth:`GraphOperator.wait` spins and the wait raises it between two executor slices:
    raised anywhere, it could land inside rclpy's executor or a callback, where it can be
    swallowed (a hardware job once went on with its drop for 300 s after Ctrl-C) or leave
    the executor broken for the safe stop that follows. Outside a wait, and for a second
    Ctrl-C, it raises at once.
    """

    def __init__(self) -> None:
        self.pending = False
        self.waiting = 0

    def install(self) -> None:
        """Handle SIGINT (the main thread only)."""
        signal.signal(signal.SIGINT, self)

    def __call__(self, _signum: int, _frame: FrameType | None) -> None:
        if self.waiting and not self.pending:
            self.pending = True
            return
        self.pending = False
        raise KeyboardInterrupt

    def check(self) -> None:
        """Raise the noted Ctrl-C (once)."""
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt


#: The process's one Ctrl-C state (used by GraphOperator.wait whether installed or not).
INTERRUPT = Interrupt()


class GraphOperator:
    """One node and executor on ``ctx``, with the rig's services and parameter clients."""

    def __init__(self, ctx: Context, graph: Graph, name: str,
                 param_nodes: tuple[str, ...] = ('sim_rig', 'lqr_controller')) -> None:
        self.graph = graph
        self.node = Node(name, context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.drop = self.node.create_client(Trigger, 'sim_rig/drop_test')
        self.reset = self.node.create_client(Trigger, 'sim_rig/reset')
        self.params = {n: AsyncParameterClient(self.node, n) for n in param_nodes}

    def wait(self, what: str, predicate: Callable[[], bool], timeout_s: float,
             progress: Callable[[], object] | None = None) -> None:
        """Spin until ``predicate()``; StageError naming ``what`` after ``timeout_s``.

        With ``progress``, ``timeout_s`` is a stall limit: the wait goes on as long as the
        value ``progress()`` returns keeps changing (the rig's time advancing, say), however
        slowly the machine runs, and fails only when it stands still for ``timeout_s``.
        """
        INTERRUPT.waiting += 1
        try:
            self._wait(what, predicate, timeout_s, progress)
        finally:
            INTERRUPT.waiting -= 1

    def _wait(self, what: str, predicate: Callable[[], bool], timeout_s: float,
              progress: Callable[[], object] | None) -> None:
        INTERRUPT.check()
        deadline = time.monotonic() + timeout_s
        last = progress() if progress is not None else None
        while not predicate():
            INTERRUPT.check()
            if progress is not None:
                now = progress()
                if now != last:
                    last = now
                    deadline = time.monotonic() + timeout_s
            if time.monotonic() > deadline:
                stalled = ' with no progress' if progress is not None else ''
                raise WaitTimeout(f'timed out after {timeout_s:.0f} s{stalled} waiting for '
                                  f'{what}')
            self.graph.check_alive()
            self.executor.spin_once(timeout_sec=0.02)

    def ready(self) -> bool:
        """True when the rig's services and every parameter service answer."""
        return self.drop.service_is_ready() and self.reset.service_is_ready() and \
            all(c.services_are_ready() for c in self.params.values())

    def trigger(self, client: Any) -> str:
        """Call a Trigger service; StageError if it refuses."""
        future = client.call_async(Trigger.Request())
        self.wait(f'service {client.srv_name}', future.done, 10.0)
        res = future.result()
        if not res.success:
            raise StageError(f'{client.srv_name} refused: {res.message}')
        return str(res.message)

    def set_params(self, node: str, values: dict[str, object]) -> None:
        """Set parameters of ``node`` atomically; StageError with its reason if refused.

        Sent once the node's parameter services are matched, and sent again (the same
        values: idempotent) when no answer comes in 10 s: a request or its answer that goes
        out before both directions of the service are matched is lost (a node just
        restarted, on a loaded machine, answered nothing otherwise).
        """
        self.wait(f'the parameter services of {node}', self.params[node].services_are_ready,
                  30.0)
        what = f'parameters {list(values)} on {node}'
        for attempt in range(SET_TRIES):
            future = self.params[node].set_parameters_atomically(
                [Parameter(k, value=v) for k, v in values.items()])
            try:
                self.wait(what, future.done, 10.0)
                break
            except WaitTimeout:
                future.cancel()
                if attempt == SET_TRIES - 1:
                    raise
        result = future.result().result
        if not result.successful:
            raise StageError(f'{node} refused {values}: {result.reason}')

    def close(self) -> None:
        """Destroy the node and the executor."""
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()
