"""The harness that tests and benchmarks drive a running graph with: one probe, one clock.

:class:`GraphProbe` is a :class:`GraphOperator` (services, parameters, waits that check the
graph's processes) that also hears: every status on ``/diagnostics`` (all of them, and the
latest of each name), optionally the rig's ``/clock``, and the topics its user records
(each message turned into a row by the user's function, every number checked finite).

:class:`RigClock` measures waits in the rig's time (a lock-stepped sim rig runs as fast as
the loop answers, so a loaded machine slows the rig instead of making samples late): a
timeout is so many seconds of rig time, and a wait fails early only when the rig's time stands
still for ``stall_s`` of wall time. The time source is the user's: the newest ``/clock`` or
the newest ``sim/truth`` stamp heard.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable, TypeVar

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.context import Context
from rclpy.qos import QoSProfile, ReliabilityPolicy

from his_control.core.units import NS
from his_control.orchestration.graph import Graph
from his_control.orchestration.operator import GraphOperator, StageError

#: Every message a probe records, kept (a probe that misses one would judge wrongly).
DEEP = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
#: ``/clock``: only the newest value matters.
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
#: The status sim_rig publishes its time in, and the key.
RIG_STATUS = ('sim_rig: rig', 'sim_time_s')
R = TypeVar('R')


@dataclass
class Diag:
    """One diagnostic status as heard: receipt (monotonic s), level, message, values, and its
    array's stamp (ns, the publisher's clock; 0 for a bare status)."""

    rx: float
    name: str
    level: int
    message: str
    values: dict[str, str]
    stamp: int = 0


def diag_of(status: DiagnosticStatus, stamp: int = 0) -> Diag:
    """A received status as a :class:`Diag`, heard now."""
    return Diag(time.monotonic(), status.name, int.from_bytes(status.level, 'little'),
                status.message, {kv.key: kv.value for kv in status.values}, stamp)


def numbers(msg: Any) -> list[float]:
    """The float fields of a JointState, Vector3Stamped, PointStamped or WrenchStamped."""
    if hasattr(msg, 'effort'):
        return [*msg.position, *msg.velocity, *msg.effort]
    if hasattr(msg, 'vector'):
        return [msg.vector.x, msg.vector.y, msg.vector.z]
    if hasattr(msg, 'point'):
        return [msg.point.x, msg.point.y, msg.point.z]
    if hasattr(msg, 'wrench'):
        w = msg.wrench
        return [w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z]
    return []


def _stamp(msg: Any) -> int:
    return int(msg.header.stamp.sec) * NS + int(msg.header.stamp.nanosec)


class GraphProbe(GraphOperator):
    """A :class:`GraphOperator` that records what the graph says (see the module doc)."""

    def __init__(self, ctx: Context, graph: Graph, name: str,
                 param_nodes: tuple[str, ...] = ('sim_rig', 'lqr_controller'),
                 clock: bool = False) -> None:
        super().__init__(ctx, graph, name, param_nodes)
        self.heard = 0                      # messages taken in (every callback counts one)
        self.diags: list[Diag] = []
        self.latest_of: dict[str, Diag] = {}
        self.nonfinite: list[str] = []      # topics that carried a non-finite number
        self.rig_ns: int | None = None      # the newest /clock (with ``clock``)
        self._pending: list[tuple[str, Any]] = []
        self._lifecycle_clients: dict[str, Any] = {}
        self.answers: list[str] = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, DEEP)
        if clock:
            from rosgraph_msgs.msg import Clock
            self.node.create_subscription(Clock, '/clock', self._on_clock, CLOCK_QOS)

    # --- hearing --------------------------------------------------------------------------
    def record(self, msg_type: Any, topic: str, row: Callable[[Any], R | None],
               qos: QoSProfile = DEEP, check_finite: bool = True) -> list[R]:
        """Subscribe ``topic``; the list that ``row(msg)`` of every message is appended to
        (None: not kept). With ``check_finite`` a non-finite number is noted in
        :attr:`nonfinite` (and the row still kept)."""
        rows: list[R] = []

        def callback(msg: Any) -> None:
            self.heard += 1
            if check_finite and not all(math.isfinite(v) for v in numbers(msg)):
                self.nonfinite.append(topic)
            value = row(msg)
            if value is not None:
                rows.append(value)
        self.node.create_subscription(msg_type, topic, callback, qos)
        return rows

    def record_stamps(self, msg_type: Any, topic: str, qos: QoSProfile = DEEP) -> list[int]:
        """The header stamps (ns) of every message on ``topic``, checked finite."""
        return self.record(msg_type, topic, _stamp, qos)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        self.heard += 1
        stamp = _stamp(msg)
        for status in msg.status:
            d = diag_of(status, stamp)
            self.diags.append(d)
            self.latest_of[d.name] = d

    def _on_clock(self, msg: Any) -> None:
        t = int(msg.clock.sec) * NS + int(msg.clock.nanosec)
        if self.rig_ns is None or t > self.rig_ns:
            self.rig_ns = t

    # --- the diagnostics table ------------------------------------------------------------
    def diags_of(self, name: str, since: float = 0.0) -> list[Diag]:
        """Every status of ``name`` heard at or after ``since`` (monotonic s)."""
        return [d for d in self.diags if d.name == name and d.rx >= since]

    def latest(self, name: str) -> Diag | None:
        """The newest status of ``name``, or None."""
        return self.latest_of.get(name)

    def value(self, name: str, key: str) -> str | None:
        """A value of the newest status of ``name`` (``message`` gives its message)."""
        d = self.latest_of.get(name)
        if d is None:
            return None
        return d.message if key == 'message' else d.values.get(key)

    def fresh_status(self, name: str, timeout_s: float = 10.0) -> Diag:
        """The first status of ``name`` heard after now (its counts are current)."""
        rx = time.monotonic()
        self.wait(f'a status of {name}', lambda: bool(self.diags_of(name, rx)), timeout_s)
        return self.diags_of(name, rx)[0]

    # --- spinning in wall time ------------------------------------------------------------
    def drain(self, max_s: float = 2.0) -> None:
        """Take in what has arrived: spin until three turns in a row bring nothing new (at
        most ``max_s``)."""
        idle, deadline = 0, time.monotonic() + max_s
        while idle < 3 and time.monotonic() < deadline:
            heard = self.heard
            self.executor.spin_once(timeout_sec=0.0)
            idle = idle + 1 if self.heard == heard else 0

    def call_later(self, what: str, client: Any) -> None:
        """Call a Trigger service without waiting; :meth:`spin_for` checks its answer."""
        from std_srvs.srv import Trigger
        self._pending.append((what, client.call_async(Trigger.Request())))

    def spin_for(self, seconds: float) -> None:
        """Spin for ``seconds`` of wall time; StageError if a :meth:`call_later` was
        refused (its answers go to :attr:`answers`)."""
        deadline = time.monotonic() + seconds
        while True:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.05,
                                                             deadline - time.monotonic())))
            for what, future in list(self._pending):
                if future.done():
                    self._pending.remove((what, future))
                    res = future.result()
                    if not res.success:
                        raise StageError(f'{what} refused: {res.message}')
                    self.answers.append(res.message)
            if time.monotonic() >= deadline:
                return

    def lifecycle(self, node: str, transition: str, timeout_s: float = 20.0) -> bool:
        """Request the lifecycle ``transition`` ('configure', 'activate', 'deactivate',
        'cleanup', 'shutdown') of the managed node ``node``; its success."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        client = self._lifecycle_clients.get(node)
        if client is None:
            client = self.node.create_client(ChangeState, f'{node}/change_state')
            self._lifecycle_clients[node] = client
        self.wait(f'{node}/change_state', client.service_is_ready, timeout_s)
        ids = {'configure': Transition.TRANSITION_CONFIGURE,
               'activate': Transition.TRANSITION_ACTIVATE,
               'deactivate': Transition.TRANSITION_DEACTIVATE,
               'cleanup': Transition.TRANSITION_CLEANUP,
               'shutdown': Transition.TRANSITION_UNCONFIGURED_SHUTDOWN}
        req = ChangeState.Request()
        req.transition.id = ids[transition]
        future = client.call_async(req)
        self.wait(f'{node} {transition}', future.done, timeout_s)
        return bool(future.result().success)

    def recording(self, topics: int, since: float = 0.0,
                  status: str = 'mcap_recorder: bag') -> bool:
        """True when a recorder status heard after ``since`` says it records ``topics``
        topics and has written a message."""
        found = [d for d in self.diags_of(status, since) if d.values.get('topics') == str(topics)]
        return bool(found) and int(found[-1].values.get('messages_written', 0)) > 0


class RigClock:
    """Waits in the rig's time (see the module doc).

    ``source`` returns the rig's newest time heard (ns; None or 0 before any). The rig's time
    stands still when it advances less than ``min_progress_s`` in ``stall_s`` of wall time
    (0: any advance counts); a lock-stepped rig whose commands stopped coming steps once per
    lock-step timeout, which a ``min_progress_s`` above that step rate catches as well.
    """

    def __init__(self, probe: GraphProbe, source: Callable[[], int | None], stall_s: float,
                 min_progress_s: float = 0.0) -> None:
        self.probe = probe
        self.source = source
        self.stall_s = stall_s
        self.min_progress_ns = int(min_progress_s * NS)
        self.start_ns = 0
        self._mark = (0, time.monotonic())      # (rig ns, wall s) of the last progress

    def heard_ns(self) -> int:
        """The newest rig time heard so far (0 before any), without spinning."""
        return self.source() or 0

    def now_ns(self) -> int:
        """The rig's time as far as heard, after taking in what the probe has queued: a lower
        bound of the rig's time now (0 before any sample)."""
        self.probe.drain()
        return self.heard_ns()

    def start(self) -> None:
        """Mark the start of a run: :meth:`elapsed_s` counts from here."""
        self.start_ns = self.now_ns()
        self._mark = (self.start_ns, time.monotonic())

    def elapsed_s(self) -> float:
        """Rig seconds since :meth:`start`."""
        return (self.heard_ns() - self.start_ns) / NS

    def stalled(self) -> str | None:
        """Why the rig's time counts as stood still now, or None."""
        rig, wall = self.heard_ns(), time.monotonic()
        progressed = rig - self._mark[0] >= self.min_progress_ns if self.min_progress_ns \
            else rig != self._mark[0]
        if progressed:
            self._mark = (rig, wall)
            return None
        if wall - self._mark[1] > self.stall_s:
            return (f'the rig time stood still: {(rig - self._mark[0]) / 1e6:.1f} ms of rig '
                    f'time in {wall - self._mark[1]:.0f} s of wall time')
        return None

    def check(self) -> None:
        """StageError if the rig's time stood still."""
        why = self.stalled()
        if why is not None:
            raise StageError(why)

    def wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Spin until ``predicate()`` (True), ``timeout_s`` of rig time passed or the rig's
        time stood still for ``stall_s`` of wall time (or ``timeout_s``, if longer): False.
        The graph's processes are checked alive throughout."""
        start = self.now_ns()
        self._mark = (start, time.monotonic())
        stall = max(self.stall_s, timeout_s)
        while not predicate():
            self.probe.executor.spin_once(timeout_sec=0.01)
            self.probe.graph.check_alive()
            now, wall = self.heard_ns(), time.monotonic()
            if now != self._mark[0]:
                self._mark = (now, wall)
                if start == 0:
                    start = now             # the rig's first sample: its time begins
            if start and now - start > timeout_s * NS or wall - self._mark[1] > stall:
                return bool(predicate())
        return True

    def until(self, what: str, predicate: Callable[[], bool], timeout_s: float) -> None:
        """Wait for ``predicate()``, at most ``timeout_s`` of rig time; StageError."""
        self.probe.graph.check_alive()
        if not self.wait(predicate, timeout_s):
            raise StageError(f'timed out waiting for {what} ({timeout_s} s of rig time)')
        self.probe.graph.check_alive()

    def spin(self, seconds: float) -> None:
        """Let ``seconds`` of rig time pass."""
        self.spin_to(self.now_ns() + int(seconds * NS))

    def spin_to(self, t_ns: int) -> None:
        """Spin until the rig's time passes ``t_ns``."""
        self.until(f'rig time {t_ns / NS:.3f} s', lambda: self.heard_ns() >= t_ns,
                   max(0.0, (t_ns - self.now_ns()) / NS) + 10.0)

    def said(self, name: str, since: float, level: int, start: str | tuple[str, ...],
             timeout_s: float = 5.0, accept: tuple[str, ...] = ()) -> Diag:
        """Wait for a status of ``name`` heard after ``since`` with ``level`` and a message
        starting ``start`` (or one of ``accept``): it, or StageError listing what was said."""
        p = self.probe

        def found() -> Diag | None:
            return next((d for d in p.diags_of(name, since)
                         if d.level == level and (d.message in accept if accept
                                                  else d.message.startswith(start))), None)
        self.wait(lambda: found() is not None, timeout_s)
        p.graph.check_alive()
        d = found()
        if d is None:
            heard = [(x.level, x.message) for x in p.diags_of(name, since)]
            raise StageError(f'{name} did not say {accept or start!r} (level {level}) in '
                             f'{timeout_s} s of rig time: {heard}')
        return d

    def status_after(self, name: str, timeout_s: float = 10.0) -> Diag:
        """The first status of ``name`` heard after now, waited for in rig time."""
        rx = time.monotonic()
        self.until(f'a status of {name}', lambda: bool(self.probe.diags_of(name, rx)),
                   timeout_s)
        return self.probe.diags_of(name, rx)[0]

    def rig_time_after(self) -> int:
        """An upper bound of the rig's time when this is called: the time sim_rig reports in
        the second status it publishes after now (the first may have been on its way)."""
        rx = time.monotonic()
        name, key = RIG_STATUS
        self.until(f'two {name} statuses',
                   lambda: len(self.probe.diags_of(name, rx)) >= 2, 10.0)
        second = self.probe.diags_of(name, rx)[1]
        return (round(float(second.values[key]) * 1000) + 1) * 1_000_000
