"""Fault injection on the simulated rig, the whole loop as separate node processes.

One graph for the module: ``sim_rig`` (200 Hz), ``lvdt_left``, ``lvdt_right``,
``roll_estimator`` and ``lqr_controller`` (mode active, autostart), plus an ``mcap_recorder``
per test recording into the test's ``tmp_path``. The rig runs on its own clock (``/clock``,
every node on sim time) in lock step with the controller, at most as fast as real time: it
waits for the command of each sample (``lockstep_timeout_s`` of wall time, then steps on
without it), so a slow or loaded machine slows the rig's time instead of making samples late,
stale or skipped, and every figure below is judged in rig time. Real-time behaviour under load
is what the benchmarks measure (bench/bench_loop.py, bench/soak.py, bench/bench_flood.py).

A probe node in this process hears what the rig does (``sim/truth``: the 'his_motor' effort
is the motor speed command the rig applies, its velocity the motor speed) and what the nodes
say on ``/diagnostics``; each test also reads its bag back. Waits end on rig time (a timeout
is so many seconds of rig time), or when the rig's time stands still for ``STALL_S`` of wall
time. The faults:

1. an LVDT reading NaN, infinity, out of stroke, stuck, spiking, or dropping out (sim_rig's
   live ``fault_<side>.mode``);
2. left/right samples with skewed or out-of-order stamps (relayed through this process);
3. the estimator, then the controller, killed with SIGKILL;
4. an FVI sweep beyond its roll limit;
5. the recorder killed with SIGKILL.

Every test prints its measured figure (``pytest -s`` shows them). The tests share the graph
and leave it running the loop as they found it (a killed node is started again).
"""
from __future__ import annotations

import bisect
import math
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PointStamped, Vector3Stamped, WrenchStamped  # noqa: E402
from rclpy.context import Context  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from his_control.core.params import load_node_yaml  # noqa: E402
from his_control.domains import claim_domain  # noqa: E402
from his_control.recording.bag_reader import (Bag, joint_field, read_bag,  # noqa: E402
                                              recover_bag)
from his_control.resources import config_path  # noqa: E402
from his_control.orchestration.description import (SIM_TIME, lockstep_rig,  # noqa: E402
                                                   start_node)
from his_control.orchestration.graph import Graph, NodeProcess  # noqa: E402
from his_control.orchestration.harness import (Diag, GraphProbe,  # noqa: E402
                                               RigClock, diag_of)
from his_control.ros.msgs import SENSOR_QOS, stamp_to_ns  # noqa: E402
from his_control.core.units import NS  # noqa: E402

MS = 1_000_000
RIG = load_node_yaml(config_path('sim_rig.yaml'), 'sim_rig')
LVDT = load_node_yaml(config_path('lvdt_driver.yaml'), 'lvdt_left')
EST = load_node_yaml(config_path('roll_estimator.yaml'), 'roll_estimator')
CTRL = load_node_yaml(config_path('lqr_controller.yaml'), 'lqr_controller')
#: The rig's sample period (s): sim/truth, lvdt/*/raw.
PERIOD_S = 1.0 / RIG['publish_rate_hz']
#: lqr_controller's watchdog timer period (his_control/ros/lqr_controller.py).
WATCHDOG_PERIOD_S = 0.02
#: Consecutive rig samples at exactly zero command that count as "the motor stopped".
HOLD = 20
#: Wall time sim_rig waits for the command of a sample before it steps on without it (a
#: killed controller: 10 samples a second). Far above the loop's round trip, even loaded.
LOCKSTEP_TIMEOUT_S = 0.1
#: The rig's pace at most (sim seconds per wall second): in lock step it steps on as soon as
#: the command is in, up to this; slower when the loop's round trip is longer. Not faster:
#: the probe, outside the lock step, hears about 7 messages a sample and must keep up.
RTF = 1.0
#: Every node on the rig's clock.
SIM = SIM_TIME
#: Wall time the rig's time may stand still before a wait fails (s).
STALL_S = 60.0
TOPICS_VALUES = ('lvdt/left/displacement', 'lvdt/right/displacement', 'roll/estimate',
                 'roll/measured', 'actuator/speed_cmd')


@dataclass
class Relay:
    """Forwards the rig's raw LVDT samples to the drivers, skewing or reordering stamps."""

    skew_ns: dict[str, int] = field(default_factory=lambda: {'left': 0, 'right': 0})
    reorder_every: dict[str, int] = field(default_factory=lambda: {'left': 0, 'right': 0})
    count: dict[str, int] = field(default_factory=lambda: {'left': 0, 'right': 0})
    held: dict[str, Vector3Stamped | None] = field(
        default_factory=lambda: {'left': None, 'right': None})
    reordered: dict[str, int] = field(default_factory=lambda: {'left': 0, 'right': 0})
    skewed: list[int] = field(default_factory=list)   # rig stamps relayed skewed (right)


class Probe(GraphProbe):
    """The test's node (the harness's probe): what it records of the rig and the loop, and
    the relay of case 2."""

    def __init__(self, ctx: Any, graph: Graph) -> None:
        super().__init__(ctx, graph, 'fault_probe', param_nodes=('sim_rig',))
        # sim/truth rows: stamp, command (rad/s), motor speed (rad/s), roll (rad),
        # applied disturbance (N*m), true z left, true z right (m)
        self._truth_index: list[int] | None = None
        self.truth_rx = 0.0
        self.truth: list[tuple[int, float, float, float, float, float, float]] = self.record(
            JointState, 'sim/truth', self._truth_row, check_finite=False)
        # stamp, rad/s, rx
        self.cmds: list[tuple[int, float, float]] = self.record(
            JointState, 'actuator/speed_cmd', lambda m: (
                stamp_to_ns(m.header.stamp), joint_field(m, 'his_motor', 'velocity'),
                time.monotonic()))
        # stamp, roll, valid, rx
        self.estimate: list[tuple[int, float, bool, float]] = self.record(
            JointState, 'roll/estimate', lambda m: (
                stamp_to_ns(m.header.stamp), m.position[0],
                (joint_field(m, 'estimate_valid', 'position') or 0.0) > 0.5, time.monotonic()))
        self.measured = self.record_stamps(Vector3Stamped, 'roll/measured')
        self.disp: dict[str, list[tuple[int, float]]] = {
            side: self.record(PointStamped, f'lvdt/{side}/displacement',
                              lambda m: (stamp_to_ns(m.header.stamp), m.point.z), SENSOR_QOS)
            for side in ('left', 'right')}
        self.moment: list[tuple[int, float]] = self.record(
            WrenchStamped, 'disturbance/roll_moment',
            lambda m: (stamp_to_ns(m.header.stamp), m.wrench.torque.x), check_finite=False)
        self.progress: list[Diag] = self.record(DiagnosticStatus, 'fvi/progress', diag_of)
        self.relay: Relay | None = None
        self._relay_io: list[Any] = []

    def _truth_row(self, msg: JointState) -> tuple[int, float, float, float, float, float,
                                                   float]:
        if self._truth_index is None:
            names = list(msg.name)
            self._truth_index = [names.index(n) for n in
                                 ('his_motor', 'roll', 'roll_actuator', 'lvdt_left',
                                  'lvdt_right')]
        m, r, d, zl, zr = self._truth_index
        self.truth_rx = time.monotonic()
        return (stamp_to_ns(msg.header.stamp), msg.effort[m], msg.velocity[m],
                msg.position[r], msg.effort[d], msg.position[zl], msg.position[zr])

    # --- the relay (case 2) ---------------------------------------------------------------
    def start_relay(self) -> Relay:
        """Forward lvdt/<side>/raw to inject/<side>/raw (the drivers' remapped input)."""
        self.relay = Relay()
        for side in ('left', 'right'):
            pub = self.node.create_publisher(Vector3Stamped, f'inject/{side}/raw', SENSOR_QOS)
            sub = self.node.create_subscription(
                Vector3Stamped, f'lvdt/{side}/raw',
                lambda m, side=side, pub=pub: self._relay(side, pub, m), SENSOR_QOS)
            self._relay_io += [pub, sub]
        return self.relay

    def stop_relay(self) -> None:
        for io in self._relay_io:
            if hasattr(io, 'publish'):
                self.node.destroy_publisher(io)
            else:
                self.node.destroy_subscription(io)
        self._relay_io = []
        self.relay = None

    def _relay(self, side: str, pub: Any, msg: Vector3Stamped) -> None:
        relay = self.relay
        if relay is None:
            return
        skew = relay.skew_ns[side]
        if skew:
            if side == 'right':
                relay.skewed.append(stamp_to_ns(msg.header.stamp))
            t = stamp_to_ns(msg.header.stamp) + skew
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, NS)
        relay.count[side] += 1
        held = relay.held[side]
        every = relay.reorder_every[side]
        if held is not None:
            pub.publish(msg)            # the newer one first ...
            pub.publish(held)           # ... then the one held back: out of order
            relay.held[side] = None
            relay.reordered[side] += 1
        elif every and relay.count[side] % every == 0:
            relay.held[side] = msg
        else:
            pub.publish(msg)

    # --- views ----------------------------------------------------------------------------
    def truth_array(self, since_ns: int = 0) -> np.ndarray:
        rows = self.truth[bisect.bisect_left(self.truth, (since_ns,)):]
        return np.array(rows, dtype=float).reshape(-1, 7)


def zero_run_start(truth: np.ndarray, t_end_ns: int) -> int | None:
    """Stamp where the run of exactly-zero applied motor commands that lasts to ``t_end_ns``
    began, or None when the rig applied a command at ``t_end_ns``."""
    rows = truth[truth[:, 0] <= t_end_ns]
    if rows.shape[0] == 0 or rows[-1, 1] != 0.0:
        return None
    moving = np.flatnonzero(rows[:, 1] != 0.0)
    return int(rows[moving[-1] + 1 if moving.size else 0, 0])


def zero_from(truth: np.ndarray, since_ns: int, hold: int = HOLD) -> int | None:
    """Stamp of the first rig sample at or after ``since_ns`` from which the applied motor
    command is exactly zero for ``hold`` samples, or None."""
    t, u = truth[:, 0], truth[:, 1]
    run = 0
    for i in range(len(t)):
        if t[i] < since_ns:
            continue
        run = run + 1 if u[i] == 0.0 else 0
        if run >= hold:
            return int(t[i - hold + 1])
    return None


class Loop(RigClock):
    """The running graph and the probe, waits in the rig's time (the newest sim/truth stamp
    heard: the harness's :class:`RigClock`), and the helpers every test uses."""

    probe: Probe

    def __init__(self, graph: Graph, probe: Probe) -> None:
        super().__init__(probe, lambda: probe.truth[-1][0] if probe.truth else 0, STALL_S)
        self.graph = graph

    def node(self, name: str) -> NodeProcess | None:
        return next((p for p in self.graph.nodes if p.name == name), None)

    def call(self, client: Any, what: str) -> str:
        self.until(f'the {what} service', client.service_is_ready, 20.0)
        return self.probe.trigger(client)

    def set_rig(self, **params: str) -> None:
        """Set sim_rig's parameters (``fault_left__mode``: ``fault_left.mode``)."""
        self.until('the sim_rig parameter services',
                   self.probe.params['sim_rig'].services_are_ready, 20.0)
        self.probe.set_params('sim_rig', {k.replace('__', '.'): v for k, v in params.items()})

    def fresh_status(self, name: str, timeout_s: float = 5.0) -> Diag:
        """The first status of ``name`` heard after now (its counts are current)."""
        return self.status_after(name, timeout_s)

    # --- nodes ----------------------------------------------------------------------------
    def start_drivers(self, inject: bool = False) -> None:
        for side in ('left', 'right'):
            start_node(self.graph, f'lvdt_{side}', params=SIM,
                       remaps={f'lvdt/{side}/raw': f'inject/{side}/raw'} if inject else None)

    def start_estimator(self) -> None:
        start_node(self.graph, 'roll_estimator', params=SIM)

    def start_controller(self) -> None:
        start_node(self.graph, 'lqr_controller',
                   params={**SIM, 'autostart': True, 'mode': 'active'})

    def kill(self, which: str | NodeProcess) -> tuple[int, int]:
        """SIGKILL a node's process group; forget it. The rig's time at the kill (ns): a lower
        and an upper bound."""
        proc = self.node(which) if isinstance(which, str) else which
        assert proc is not None and proc.alive(), f'{which} is not running'
        t_kill = self.now_ns()
        os.killpg(proc.popen.pid, signal.SIGKILL)
        assert proc.popen.wait(timeout=10) == -signal.SIGKILL
        self.graph.stop_node(proc)
        return t_kill, self.rig_time_after()

    def start_recorder(self, folder: Path, topics: tuple[str, ...], present: int = 0,
                       **params: object) -> NodeProcess:
        """An mcap_recorder process on ``topics``; returns once it records all of them (or
        the first ``present``: the others have no publisher yet)."""
        proc = start_node(self.graph, 'mcap_recorder', params={
            **SIM, 'topics': ','.join(topics), 'output': str(folder), 'discovery_period_s': 0.25,
            'record_node_parameters': False, **params})
        since = time.monotonic()
        self.until('the recorder to record every topic',
                   lambda: self.probe.recording(present or len(topics), since), 40.0)
        return proc

    def stop_recorder(self, proc: NodeProcess, folder: Path) -> Bag:
        """Stop the recorder cleanly (SIGINT) and read its bag: closed, undamaged."""
        self.graph.stop_node(proc, timeout_s=15.0)
        assert proc.popen.returncode == 0, proc.log_tail()
        bag = read_bag(folder)
        assert bag.ok, bag.damage
        return bag

    # --- the loop's state -----------------------------------------------------------------
    def running(self) -> bool:
        """True when the loop drives the motor: the rig heard in the last 2 s (wall), the
        newest estimate valid and at most 0.5 s older than the rig's newest sample, and a
        non-zero applied command in the rig's last samples."""
        p = self.probe
        if len(p.truth) < HOLD or not p.estimate or not p.estimate[-1][2]:
            return False
        if time.monotonic() - p.truth_rx > 2.0 or p.truth[-1][0] - p.estimate[-1][0] > NS // 2:
            return False
        return any(r[1] != 0.0 for r in p.truth[-2 * HOLD:])

    def restart(self, who: str, start: Callable[[], None]) -> None:
        """Reset the rig, start a new ``who`` and wait for the loop to drive the motor."""
        self.call(self.probe.reset, 'reset')
        t0 = time.monotonic()
        start()
        self.wait_running(f'the loop to run on a new {who}', 60.0)
        print(f'{who} restarted: the loop drives the motor again after '
              f'{time.monotonic() - t0:.1f} s (wall)')

    def wait_running(self, what: str = 'the loop to drive the motor',
                     timeout_s: float = 30.0) -> None:
        self.graph.check_alive()
        if not self.wait(self.running, timeout_s):
            p, now = self.probe, time.monotonic()
            names = ('sim_rig: rig', 'lvdt_left: sensor', 'lvdt_right: sensor',
                     'roll_estimator: estimate', 'lqr_controller: controller')
            said = {n: (d.level, d.message) for n in names if (d := p.latest(n)) is not None}
            pytest.fail(
                f'timed out waiting for {what} ({timeout_s} s of rig time): {len(p.truth)} rig '
                f'samples, the last {now - p.truth_rx:.2f} s ago, non-zero commands in the '
                f'last {2 * HOLD}: {sum(r[1] != 0.0 for r in p.truth[-2 * HOLD:])}; last '
                f'estimate {"valid" if p.estimate and p.estimate[-1][2] else "invalid"}, '
                f'{now - p.estimate[-1][3] if p.estimate else math.inf:.2f} s ago; said {said}')


@pytest.fixture(scope='module')
def loop(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Loop]:
    """The graph, started once for the module, and the probe (own domain and context)."""
    with claim_domain() as claim:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=claim.domain_id)
        probe: Probe | None = None
        try:
            # Nodes here are SIGKILLed and restarted: Fast DDS 2.14's shared-memory transport
            # may then never deliver to the restarted process (eProsima/Fast-DDS#5053), so
            # the graph uses UDP only, as a rig that restarts crashed nodes should.
            env = dict(os.environ, FASTDDS_BUILTIN_TRANSPORTS='UDPv4')
            with Graph(claim.domain_id, tmp_path_factory.mktemp('fault_graph_logs'),
                       env=env) as graph:
                t0 = time.monotonic()
                start_node(graph, 'sim_rig', params=lockstep_rig(LOCKSTEP_TIMEOUT_S, RTF))
                probe = Probe(ctx, graph)
                lp = Loop(graph, probe)
                lp.start_drivers()
                lp.start_estimator()
                lp.start_controller()
                lp.wait_running('the graph to start and the loop to run', 90.0)
                print(f'\ngraph up and the loop running after {time.monotonic() - t0:.1f} s')
                yield lp
        finally:
            if probe is not None:
                probe.close()
            rclpy.try_shutdown(context=ctx)


@pytest.fixture
def rig(loop: Loop) -> Iterator[Loop]:
    """The loop, checked running at the start, with no fault left behind at the end."""
    loop.graph.check_alive()
    loop.probe.nonfinite.clear()
    if not loop.running():
        loop.call(loop.probe.reset, 'reset')
        loop.wait_running()
    yield loop
    for proc in [n for n in loop.graph.nodes if n.name in ('mcap_recorder', 'fvi_sweep')]:
        loop.graph.stop_node(proc)          # left by a failed test
    assert loop.probe.nonfinite == [], \
        f'non-finite values published on {sorted(set(loop.probe.nonfinite))}'


def command_bound(lp: Loop, seconds: float) -> float:
    """The largest |applied command| over the next ``seconds`` with no fault (rad/s)."""
    t0 = lp.now_ns()
    lp.spin(seconds)
    u = lp.probe.truth_array(t0)[:, 1]
    assert u.size > 0.3 * seconds / PERIOD_S and np.any(u != 0.0)
    return float(np.max(np.abs(u)))


def kept_running(lp: Loop, t0: int, t1: int, ctrl_before: Diag, what: str) -> None:
    """Between the stamps ``t0`` and ``t1`` the estimate stayed valid and the controller
    answered no estimate with 'invalid' (its count on /diagnostics, heard after ``t1``)."""
    p = lp.probe
    est = [e[2] for e in p.estimate if t0 <= e[0] <= t1]
    assert len(est) > 0.3 * (t1 - t0) / NS / PERIOD_S and all(est), \
        f'{what}: the estimate went invalid'
    rx = time.monotonic()
    lp.until('a controller status',
             lambda: bool(p.diags_of('lqr_controller: controller', rx)), 5.0)
    after = p.latest('lqr_controller: controller')
    assert after.values['invalid'] == ctrl_before.values['invalid'], \
        f'{what}: the controller stopped the motor on an invalid estimate'


def bag_rows(bag: Bag, topic: str, value: Callable[[Any], float]) -> list[tuple[int, float]]:
    """(header stamp ns, value) of every message of ``topic`` in the bag."""
    return [(stamp_to_ns(m.header.stamp), value(m)) for _, m in bag.decoded(topic)]


def bag_diags(bag: Bag) -> list[tuple[str, int, str]]:
    """(name, level, message) of every status on /diagnostics in the bag."""
    out = []
    for _, arr in bag.decoded('/diagnostics'):
        for s in arr.status:
            level = s.level if isinstance(s.level, int) else int.from_bytes(s.level, 'little')
            out.append((s.name, level, s.message))
    return out


def bag_all_finite(bag: Bag, topic: str) -> int:
    """How many messages of ``topic`` the bag holds; asserts every number in them finite."""
    n = 0
    for _, m in bag.decoded(topic):
        if hasattr(m, 'position'):
            values = [*m.position, *m.velocity, *m.effort]
        elif hasattr(m, 'point'):
            values = [m.point.x, m.point.y, m.point.z]
        else:
            values = [m.vector.x, m.vector.y, m.vector.z]
        assert all(math.isfinite(v) for v in values), f'non-finite value recorded on {topic}'
        n += 1
    return n


def _joint(name: str, attr: str) -> Callable[[Any], float]:
    return lambda m: float(joint_field(m, name, attr))


ERROR = 2
WARN = 1
CTRL_INVALID = 'estimate flagged invalid: motor stopped'
CTRL_STALE = 'estimate stale: motor stopped'
RIG_TIMEOUT = 'speed command timed out: motor stopped'
STOPPED = (CTRL_INVALID, CTRL_STALE)
#: How far sim_rig's sample time may lag the other nodes' clocks (it catches up at most 10
#: samples a tick, sim_rig.py _MAX_CATCH_UP), with a margin.
LAG_NS = int(15 * PERIOD_S * NS)
#: Scheduling and transport allowance on a loaded 2-core machine (s), for a chain of node
#: processes (rig -> driver -> estimator -> controller -> rig) and for one hop.
SLACK_S = 0.5
HOP_SLACK_S = 0.1

# --- 1. LVDT faults ------------------------------------------------------------------------
#: (side, sim_rig fault mode): both drivers, every mode that stops the sensor.
LVDT_FAULTS = (('left', 'dropout'), ('left', 'nan'), ('right', 'inf'), ('left', 'out_of_stroke'),
               ('right', 'stuck'), ('left', 'dropout'))


def _faulty(mode: str, volts: list[float]) -> bool:
    """True when every raw voltage recorded during the fault is what the fault makes."""
    if mode == 'nan':
        return all(math.isnan(v) for v in volts)
    if mode == 'inf':
        return all(math.isinf(v) for v in volts)
    if mode == 'out_of_stroke':
        return all(v == RIG['lvdt.rail_v'] for v in volts)
    if mode == 'stuck':
        return len(set(volts)) == 1
    return volts == []          # dropout: no sample at all


def test_lvdt_faults_stop_the_motor_until_cleared(rig: Loop, tmp_path: Path) -> None:
    """NaN, inf, out of stroke, stuck, dropout: the driver stops publishing and says which
    fault; the estimate goes invalid; the controller commands exactly zero, the rig applies
    zero, and both say so; clearing the fault brings the loop back."""
    p = rig.probe
    topics = ('lvdt/left/raw', 'lvdt/right/raw', 'lvdt/left/displacement',
              'lvdt/right/displacement', 'roll/estimate', 'actuator/speed_cmd', 'sim/truth',
              '/diagnostics')
    rec = rig.start_recorder(tmp_path / 'bag', topics)
    windows = []
    invalid_said: list[bool] = []
    for side, mode in LVDT_FAULTS:
        rig.wait_running(f'the loop to run before {side} {mode}')
        driver = f'lvdt_{side}: sensor'
        ctrl_before = rig.fresh_status('lqr_controller: controller')
        assert ctrl_before is not None
        rx_set, t_set = time.monotonic(), rig.now_ns()
        rig.set_rig(**{f'fault_{side}__mode': mode})
        # The rig has applied the fault once the parameter call returns; samples stamped
        # before then were good (a loaded rig takes its time to answer).
        t_applied = rig.rig_time_after()
        # ... and it says from which of its samples on (the latency's start: under load the
        # parameter call alone took a second of rig time).
        rx_applied = time.monotonic()
        rig.until(f'sim_rig to report {side} {mode}', lambda: any(
            d.values.get(f'fault_{side}') == mode
            for d in p.diags_of('sim_rig: rig', rx_applied)), 10.0)
        since = next(d for d in p.diags_of('sim_rig: rig', rx_applied)
                     if d.values.get(f'fault_{side}') == mode)
        t_fault = round(float(since.values[f'fault_{side}_since_s']) * 1000) * MS
        assert t_set - 10 * MS <= t_fault <= t_applied
        rig.until(f'{side} {mode}: an invalid estimate', lambda: any(
            not e[2] for e in p.estimate[-50:] if e[3] > rx_set), 10.0)
        said = rig.said(driver, rx_set, ERROR, f'{mode}:')
        assert said.message.endswith('not publishing')
        rig.said('roll_estimator: estimate', rx_set, ERROR, 'estimate invalid')
        # The controller says it stopped the motor: as the estimate is flagged invalid, or,
        # when the machine is so loaded that even the invalid estimates come late, as stale.
        stopped = rig.said('lqr_controller: controller', rx_set, ERROR, '', accept=STOPPED)
        invalid_said.append(stopped.message == CTRL_INVALID)
        detect = LVDT['stuck_time_s'] if mode == 'stuck' else 0.0
        bound = detect + EST['invalid_timeout_s'] + SLACK_S
        rig.spin_to(max(rig.now_ns() + 3 * NS // 10, t_fault + int((bound + 0.3) * NS)))
        ctrl_after = rig.fresh_status('lqr_controller: controller')
        answered = int(ctrl_after.values['invalid']) - int(ctrl_before.values['invalid'])
        rx_clear, t_clear = time.monotonic(), rig.now_ns()
        rig.set_rig(**{f'fault_{side}__mode': 'none'})
        rig.wait_running(f'the loop to recover after {side} {mode}', 10.0)
        truth = p.truth_array(t_set)
        t_zero = zero_run_start(truth, t_clear)
        assert t_zero is not None, f'{side} {mode}: the rig applied a command at the clear'
        # From then until the fault was cleared the rig applied exactly zero, every sample,
        # and every command the controller sent meanwhile was zero.
        held = truth[(truth[:, 0] >= t_zero) & (truth[:, 0] <= t_clear)]
        assert held.shape[0] > 0.5 * (t_clear - t_zero) / NS / PERIOD_S
        # (commands are stamped on the controller's clock, the rig's samples on the rig's,
        # which lags it by up to 10 samples when the machine is loaded)
        sent = [u for s, u, _ in p.cmds if t_zero + LAG_NS <= s <= t_clear]
        assert len(sent) > 0.3 * (t_clear - t_zero) / NS * EST['predict_rate_hz']
        assert all(u == 0.0 for u in sent)
        # Once invalid, the estimate stayed invalid until the fault was cleared.
        t_inv = next(e[0] for e in p.estimate if e[3] > rx_set and not e[2])
        assert not [e for e in p.estimate if t_inv <= e[0] <= t_clear and e[2]]
        t_back = next(int(r[0]) for r in truth if r[0] > t_clear and r[1] != 0.0)
        # The faulted side published nothing after the fault was found.
        found = t_applied + int(LVDT['stuck_time_s'] * NS if mode == 'stuck' else 0) + 50 * MS
        late = [s for s, _ in p.disp[side] if found < s < t_clear]
        assert late == [], f'{side} {mode}: {len(late)} displacements published while faulted'
        rig.until(f'the {side} driver ok again', lambda: any(
            d.level == 0 and d.message == 'ok' for d in p.diags_of(driver, rx_clear)), 5.0)
        latency = (t_zero - t_fault) / NS
        recovery = (t_back - t_clear) / NS
        print(f'{side} LVDT {mode}: motor command 0 after {latency:.3f} s (bound {bound:.2f} s:'
              f' {"stuck_time_s + " if detect else ""}invalid_timeout_s + {SLACK_S} s), held '
              f'0 for {(t_clear - t_zero) / NS:.2f} s; driven again {recovery:.3f} s after '
              'clearing')
        assert latency <= bound
        assert (t_clear - t_zero) / NS >= 0.3
        assert recovery <= 1.0
        # It answered the invalid estimates with zeros (counted 'invalid' on /diagnostics), or,
        # when it said 'stale' (above: a loaded machine), dropped them as older than
        # estimate_max_age_s on arrival, and the watchdog held zero (every command was zero).
        dropped = int(ctrl_after.values['estimates_dropped_stale']) - \
            int(ctrl_before.values['estimates_dropped_stale'])
        assert answered >= 3 or (not invalid_said[-1] and dropped >= 3), \
            f'{side} {mode}: {answered} invalid estimates answered, {dropped} dropped as stale'
        windows.append((side, mode, t_applied, t_zero, t_clear))
    bag = rig.stop_recorder(rec, tmp_path / 'bag')

    # What was recorded: the faulty raw voltages, and none of them downstream.
    for topic in topics[2:6]:
        assert bag_all_finite(bag, topic) > 1000
    raw = {s: bag_rows(bag, f'/lvdt/{s}/raw', lambda m: m.vector.x) for s in ('left', 'right')}
    disp = {s: bag_rows(bag, f'/lvdt/{s}/displacement', lambda m: m.point.z)
            for s in ('left', 'right')}
    cmd = bag_rows(bag, '/actuator/speed_cmd', _joint('his_motor', 'velocity'))
    applied = bag_rows(bag, '/sim/truth', _joint('his_motor', 'effort'))
    diags = bag_diags(bag)
    for side, mode, t_set, t_zero, t_clear in windows:
        volts = [v for s, v in raw[side] if t_set + 100 * MS <= s <= t_clear]
        assert _faulty(mode, volts), f'recorded {side} raw during {mode}: {volts[:5]}'
        assert mode == 'dropout' or len(volts) > 0.5 * (t_clear - t_set) / NS / PERIOD_S
        found = t_set + int(LVDT['stuck_time_s'] * NS if mode == 'stuck' else 0) + 50 * MS
        assert not [s for s, _ in disp[side] if found < s < t_clear]
        zeros = [u for s, u in cmd if t_zero + LAG_NS <= s <= t_clear]
        assert len(zeros) > 0.3 * (t_clear - t_zero - LAG_NS) / NS * EST['predict_rate_hz']
        assert all(u == 0.0 for u in zeros)
        in_window = [u for s, u in applied if t_zero <= s <= t_clear]
        assert len(in_window) > 0.8 * (t_clear - t_zero) / NS / PERIOD_S
        assert all(u == 0.0 for u in in_window)
        assert any(n == f'lvdt_{side}: sensor' and lv == ERROR and m.startswith(f'{mode}:')
                   for n, lv, m in diags), f'{side} {mode} not in the recorded diagnostics'
    assert any(invalid_said), 'the controller never said the estimate was flagged invalid'
    assert any(n == 'lqr_controller: controller' and lv == ERROR and m == CTRL_INVALID
               for n, lv, m in diags)


def test_lvdt_spikes_are_rejected_and_never_drive_the_motor(rig: Loop, tmp_path: Path) -> None:
    """2 V (20 mm) spikes on the right LVDT: the driver drops each one (counted, WARN), no
    published displacement is off the truth by more than the noise, the estimate stays valid
    and the motor command stays within what it is without spikes."""
    p = rig.probe
    topics = ('lvdt/right/raw', 'lvdt/right/displacement', 'actuator/speed_cmd', 'sim/truth',
              '/diagnostics')
    rec = rig.start_recorder(tmp_path / 'bag', topics)
    baseline = command_bound(rig, 2.0)
    driver = 'lvdt_right: sensor'
    before, ctrl_before = p.latest(driver), rig.fresh_status('lqr_controller: controller')
    assert before is not None and ctrl_before is not None
    rx_set, t_set = time.monotonic(), rig.now_ns()
    rig.set_rig(fault_right__mode='spike')
    rig.spin(4.0)
    t_clear = rig.now_ns()
    rig.set_rig(fault_right__mode='none')
    rig.spin(1.2)
    rig.wait_running()
    truth = p.truth_array(t_set)
    during = truth[truth[:, 0] <= t_clear]
    true_z = {int(r[0]): r[6] for r in p.truth[bisect.bisect_left(p.truth, (t_set,)):]}
    errors = [abs(z - true_z[s]) for s, z in p.disp['right'] if t_set <= s <= t_clear
              and s in true_z]
    assert len(errors) > 0.5 * (t_clear - t_set) / NS / PERIOD_S
    worst_mm = 1e3 * max(errors)
    spikes = int(p.latest(driver).values['faults_spike']) - int(before.values['faults_spike'])
    expected = RIG['fault_right.spike_probability'] * (t_clear - t_set) / NS / PERIOD_S
    peak = float(np.max(np.abs(during[:, 1])))
    print(f'right LVDT spikes ({RIG["fault_right.spike_v"]:g} V): {spikes} rejected '
          f'(about {expected:.0f} injected), worst published displacement error '
          f'{worst_mm:.2f} mm, peak motor command {peak:.2f} rad/s (without spikes '
          f'{baseline:.2f} rad/s)')
    assert worst_mm < 1.0          # 10 x the LVDT noise; a spike is 20 mm
    assert spikes >= 0.3 * expected
    assert any(d.level == WARN and d.message.startswith('spike:')
               for d in p.diags_of(driver, rx_set))
    kept_running(rig, t_set, t_clear, ctrl_before, 'spikes')
    assert peak <= 2.0 * baseline + 1.0
    bag = rig.stop_recorder(rec, tmp_path / 'bag')
    raw = bag_rows(bag, '/lvdt/right/raw', lambda m: m.vector.x)
    gain = RIG['lvdt.sensitivity_v_per_m']
    recorded_spikes = sum(1 for s, v in raw if t_set <= s <= t_clear and s in true_z
                          and abs(v - gain * true_z[s]) > 0.5 * RIG['fault_right.spike_v'])
    assert recorded_spikes >= 0.3 * expected
    disp = bag_rows(bag, '/lvdt/right/displacement', lambda m: m.point.z)
    assert max(abs(z - true_z[s]) for s, z in disp if s in true_z) < 1e-3
    applied = [u for s, u in bag_rows(bag, '/sim/truth', _joint('his_motor', 'effort'))
               if t_set <= s <= t_clear]
    assert applied and max(abs(u) for u in applied) <= 2.0 * baseline + 1.0


# --- 2. skewed and out-of-order stamps -----------------------------------------------------
def test_skewed_and_out_of_order_stamps(rig: Loop, tmp_path: Path) -> None:
    """The drivers hear the rig through a relay in this process that shifts or reorders the
    stamps. Within pair_tolerance_s the estimator pairs left and right (the pair's stamp is
    their mean); beyond it nothing pairs (counted), the estimate goes invalid and the motor
    stops; a sample older than the one before is refused by its driver (counted on
    /diagnostics) and never reaches the estimator; nothing reaches the motor that would not
    without the fault."""
    p = rig.probe
    for side in ('left', 'right'):
        rig.graph.stop_node(rig.node(f'lvdt_{side}'))
    relay = p.start_relay()
    try:
        rig.start_drivers(inject=True)
        rig.wait_running('the loop to run through the relay', 60.0)
        topics = ('inject/left/raw', 'inject/right/raw', 'roll/measured', 'actuator/speed_cmd',
                  'sim/truth', '/diagnostics')
        rec = rig.start_recorder(tmp_path / 'bag', topics)
        baseline = command_bound(rig, 1.5)
        tol_ns = int(EST['pair_tolerance_s'] * NS)

        # A: the right samples 0.4 tolerance late: still paired, at their mean stamp.
        small = 2 * (int(0.4 * tol_ns) // 2)
        ctrl_before = rig.fresh_status('lqr_controller: controller')
        relay.skewed.clear()
        relay.skew_ns['right'] = small
        rig.spin(1.5)
        relay.skew_ns['right'] = 0
        t_a, t_a_end = relay.skewed[0], relay.skewed[-1]     # rig time
        stamps = {r[0] for r in p.truth[bisect.bisect_left(p.truth, (t_a,)):]}
        paired = [m for m in p.measured if t_a <= m <= t_a_end]
        assert len(paired) > 0.3 * (t_a_end - t_a) / NS / PERIOD_S
        assert all(m - small // 2 in stamps for m in paired), 'a pair of unrelated samples'
        kept_running(rig, t_a, t_a_end, ctrl_before, 'a skew inside the tolerance')

        # B: 3 tolerances late (and 2 from the next sample): nothing pairs, the motor stops.
        rig.wait_running()
        before = p.latest('roll_estimator: estimate')
        rx_b = time.monotonic()
        relay.skewed.clear()
        relay.skew_ns['right'] = 3 * tol_ns
        rig.said('roll_estimator: estimate', rx_b, ERROR, 'estimate invalid')
        rig.said('lqr_controller: controller', rx_b, ERROR, '', accept=STOPPED)
        rig.spin(1.2)
        during = p.latest('roll_estimator: estimate')
        relay.skew_ns['right'] = 0
        t_b, t_b_end = relay.skewed[0], relay.skewed[-1]     # rig time
        rig.wait_running('the loop to recover from the skew', 10.0)
        t_zero = zero_run_start(p.truth_array(t_b), t_b_end)
        assert t_zero is not None, 'the rig applied a command with the sides unpaired'
        latency = (t_zero - t_b) / NS
        pairs = [m for m in p.measured if t_b <= m <= t_b_end]
        unmatched = int(during.values['unmatched_dropped']) - \
            int(before.values['unmatched_dropped'])
        span_samples = (during.stamp - t_b) / NS / PERIOD_S
        print(f'skew {3 * tol_ns / MS:g} ms (pair_tolerance_s {tol_ns / MS:g} ms): 0 pairs, '
              f'{unmatched} samples dropped unmatched, motor command 0 after {latency:.3f} s; '
              f'skew {small / 1e6:g} ms: {len(paired)} pairs, all at the mean stamp')
        assert pairs == [], f'{len(pairs)} pairs made of samples {3 * tol_ns / MS} ms apart'
        assert unmatched >= 0.5 * span_samples
        assert latency <= EST['invalid_timeout_s'] + SLACK_S

        # C: every 10th left sample arrives after the next one.
        rig.wait_running()
        left = 'lvdt_left: sensor'
        before_drv, before_est = p.latest(left), p.latest('roll_estimator: estimate')
        ctrl_before = rig.fresh_status('lqr_controller: controller')
        rx_c, t_c = time.monotonic(), rig.now_ns()
        relay.reorder_every['left'] = 10
        rig.spin(2.5)
        t_c_end = rig.now_ns()
        reordered = relay.reordered['left']
        relay.reorder_every['left'] = 0
        rig.spin(1.2)
        rig.wait_running()
        refused = int(p.latest(left).values['faults_time_backwards']) - \
            int(before_drv.values['faults_time_backwards'])
        jumps = int(p.latest('roll_estimator: estimate').values['resets_time_jump']) - \
            int(before_est.values['resets_time_jump'])
        rig.said(left, rx_c, WARN, 'time_backwards:')
        left_out = [s for s, _ in p.disp['left'] if t_c <= s <= t_c_end]
        truth = p.truth_array(t_c)
        window = truth[truth[:, 0] <= t_c_end]
        peak = float(np.max(np.abs(window[:, 1])))
        print(f'out of order: {reordered} left samples sent late, {refused} refused by the '
              f'driver, {jumps} estimator time-jump resets, peak motor command {peak:.2f} '
              f'rad/s (without {baseline:.2f})')
        assert reordered >= 0.5 * (t_c_end - t_c) / NS / PERIOD_S / 10
        assert refused >= 0.8 * reordered
        assert jumps == 0
        # (not vacuous: the probe heard most of the window on both topics)
        span_c = (t_c_end - t_c) / NS / PERIOD_S
        # (best effort: a loaded probe loses some; a tenth is plenty to see the order)
        assert len(left_out) > 0.1 * span_c, f'{len(left_out)} left displacements heard'
        assert all(b > a for a, b in zip(left_out, left_out[1:])), 'out of order published'
        measured = [m for m in p.measured if t_c <= m <= t_c_end]
        assert len(measured) > 0.1 * span_c, f'{len(measured)} roll measurements heard'
        assert all(b > a for a, b in zip(measured, measured[1:]))
        kept_running(rig, t_c, t_c_end, ctrl_before, 'reordered samples')
        assert peak <= 2.0 * baseline + 1.0

        bag = rig.stop_recorder(rec, tmp_path / 'bag')
        injected = [s for s, _ in bag_rows(bag, '/inject/left/raw', lambda m: m.vector.x)
                    if t_c <= s <= t_c_end]
        backwards = sum(1 for a, b in zip(injected, injected[1:]) if b < a)
        assert backwards >= 0.5 * reordered, 'the recorded input shows no reordering'
        rec_measured = [s for s, _ in bag_rows(bag, '/roll/measured', lambda m: m.vector.x)]
        assert all(b > a for a, b in zip(rec_measured, rec_measured[1:]))
        assert not [s for s in rec_measured if t_b <= s <= t_b_end]
        rec_a = [s for s in rec_measured if t_a <= s <= t_a_end]
        assert len(rec_a) > 0.3 * (t_a_end - t_a) / NS / PERIOD_S
        assert all(s - small // 2 in stamps for s in rec_a)
        applied = bag_rows(bag, '/sim/truth', _joint('his_motor', 'effort'))
        stopped = [u for s, u in applied if t_zero <= s <= t_b_end]
        assert len(stopped) > 0.5 * (t_b_end - t_zero) / NS / PERIOD_S
        assert all(u == 0.0 for u in stopped)
    finally:
        for side in ('left', 'right'):
            proc = rig.node(f'lvdt_{side}')
            if proc is not None:
                rig.graph.stop_node(proc)
        p.stop_relay()
        rig.start_drivers()
    rig.wait_running('the loop to run on the drivers again', 60.0)


# --- 3. a node killed ------------------------------------------------------------------------
def _busy_motor(rig: Loop) -> float:
    """Drop the rig (a step roll moment) and let the loop work; the motor speed (rad/s)."""
    rig.call(rig.probe.reset, 'reset')
    rig.wait_running()
    rig.call(rig.probe.drop, 'drop test')
    rig.spin(0.4)
    rig.wait_running()

    def busy() -> bool:
        """The motor turning (> 5 rad/s over the last HOLD samples) under a non-zero
        command in force."""
        truth = rig.probe.truth
        return rig.probe.cmds[-1][1] != 0.0 and truth[-1][1] != 0.0 and \
            max(abs(r[2]) for r in truth[-HOLD:]) > 5.0
    # Kill while the loop works the motor. A wait, not a look at one moment: on a loaded
    # machine the watchdog stops the motor now and then between two late estimates (a
    # look at 0.4 s once found 3.6 rad/s), and the loop drives it again at the next one.
    rig.until('the motor working under a non-zero command after the drop', busy, 3.0)
    return max(abs(r[2]) for r in rig.probe.truth[-HOLD:])


def _motor_stopped(truth: np.ndarray, t_zero: int, speed: float) -> float:
    """The largest |motor speed| from 50 ms (5 speed-loop time constants) after the command
    went to zero; asserted below 2 % of the speed it had (``speed``, measured before the
    kill, or its speed when the command went to zero if that was higher: e^-5 of it is left,
    0.7 %)."""
    after = truth[truth[:, 0] >= t_zero + 5 * RIG['actuator.speed_time_constant_s'] * NS]
    assert after.shape[0] > 10
    before = truth[truth[:, 0] <= t_zero]
    had = max(speed, float(abs(before[-1, 2]))) if before.shape[0] else speed
    left = float(np.max(np.abs(after[:, 2])))
    assert left <= 0.02 * had, f'the motor still turns at {left:.3f} rad/s (it had {had:.2f})'
    return left


def test_estimator_killed_the_controller_watchdog_stops_the_motor(
        rig: Loop, tmp_path: Path) -> None:
    p = rig.probe
    topics = ('roll/estimate', 'actuator/speed_cmd', 'sim/truth', '/diagnostics')
    rec = rig.start_recorder(tmp_path / 'bag', topics)
    speed = _busy_motor(rig)
    rx_kill = time.monotonic()
    t_kill, t_killed = rig.kill('roll_estimator')
    rig.until('the motor command zero after the kill',
              lambda: zero_from(p.truth_array(t_kill), t_kill) is not None, 10.0)
    rig.said('lqr_controller: controller', rx_kill, ERROR, CTRL_STALE)
    # (with no estimate, commands come at the watchdog's 50 Hz: the rig waits
    # lockstep_timeout_s for the other samples, about 0.3 s of wall time each 20 ms)
    rig.spin(0.5)
    t_end = rig.now_ns()
    truth = p.truth_array(t_kill)
    t_zero = zero_run_start(truth, t_end)
    assert t_zero is not None, 'the rig applied a command after the estimator died'
    latency = (t_zero - t_kill) / NS
    last_estimate = max(e[0] for e in p.estimate if e[3] < rx_kill + 1.0)
    # The controller's watchdog stopped the motor: it kept sending zero commands, fresh, so
    # the rig's own command timeout never ran out.
    zeros = [u for s, u, _ in p.cmds if s >= t_zero]
    assert zeros and all(u == 0.0 for u in zeros)
    assert len(zeros) >= 0.5 * (t_end - t_zero) / NS / WATCHDOG_PERIOD_S
    rig_said = [d for d in p.diags_of('sim_rig: rig', rx_kill + 0.5)]
    assert rig_said and all(d.values['command_timed_out'] == 'False' for d in rig_said)
    left = _motor_stopped(truth, t_zero, speed)
    bound = CTRL['estimate_timeout_s'] + WATCHDOG_PERIOD_S + SLACK_S
    print(f'estimator killed: motor command 0 after {latency:.3f} s (last estimate '
          f'{(t_kill - last_estimate) / 1e6:.0f} ms before the kill; bound {bound:.2f} s = '
          f'estimate_timeout_s + watchdog period + {SLACK_S} s), motor {speed:.1f} -> '
          f'{left:.3f} rad/s')
    assert latency <= bound
    bag = rig.stop_recorder(rec, tmp_path / 'bag')
    assert not [s for s, _ in bag_rows(bag, '/roll/estimate', lambda m: m.position[0])
                if s > t_killed]
    recorded = [u for s, u in bag_rows(bag, '/actuator/speed_cmd',
                                       _joint('his_motor', 'velocity')) if s >= t_zero]
    assert len(recorded) >= 0.5 * len(zeros) and all(u == 0.0 for u in recorded)
    applied = bag_rows(bag, '/sim/truth', _joint('his_motor', 'effort'))
    after = [u for s, u in applied if s >= t_zero]
    assert len(after) > 10 and all(u == 0.0 for u in after)
    assert any(n == 'lqr_controller: controller' and lv == ERROR and m == CTRL_STALE
               for n, lv, m in bag_diags(bag))
    rig.restart('estimator', rig.start_estimator)


def test_controller_killed_the_rig_command_timeout_stops_the_motor(
        rig: Loop, tmp_path: Path) -> None:
    p = rig.probe
    topics = ('actuator/speed_cmd', 'sim/truth', '/diagnostics')
    rec = rig.start_recorder(tmp_path / 'bag', topics)
    speed = _busy_motor(rig)
    rx_kill = time.monotonic()
    t_kill, t_killed = rig.kill('lqr_controller')
    rig.until('the motor command zero after the kill',
              lambda: zero_from(p.truth_array(t_kill), t_kill) is not None, 10.0)
    rig.said('sim_rig: rig', rx_kill, WARN, RIG_TIMEOUT)
    # (no command at all: the rig waits lockstep_timeout_s for each sample)
    rig.spin(0.2)
    t_end = rig.now_ns()
    truth = p.truth_array(t_kill - 100 * MS)
    t_zero = zero_run_start(truth, t_end)
    assert t_zero is not None and t_zero > t_kill
    timeout = RIG['actuator.command_timeout_s']
    latency = (t_zero - t_kill) / NS
    # The command in force when the rig stopped the motor: the value it applied until then.
    before = truth[truth[:, 0] < t_zero]
    in_force = before[-1, 1]
    assert in_force != 0.0
    last_cmd = max(s for s, u, _ in p.cmds if u == in_force)
    assert last_cmd <= t_killed
    held = (t_zero - last_cmd) / NS
    # The rig held the last command until it was command_timeout_s old, then applied zero.
    changed = np.flatnonzero(before[:, 1] != in_force)
    held_from = before[changed[-1] + 1 if changed.size else 0, 0]
    assert (t_zero - held_from) / NS >= 0.5 * timeout
    left = _motor_stopped(truth, t_zero, speed)
    bound = timeout + HOP_SLACK_S
    print(f'controller killed: motor command 0 after {latency:.3f} s ({held:.3f} s after its '
          f'last command; command_timeout_s {timeout:g} s; bound {bound:.2f} s), motor '
          f'{speed:.1f} -> {left:.3f} rad/s')
    assert timeout <= held <= timeout + 2 * PERIOD_S + 0.002
    assert latency <= bound
    assert rig.probe.latest('sim_rig: rig').values['command_timed_out'] == 'True'
    bag = rig.stop_recorder(rec, tmp_path / 'bag')
    recorded = bag_rows(bag, '/actuator/speed_cmd', _joint('his_motor', 'velocity'))
    assert recorded and max(s for s, _ in recorded) <= t_killed
    applied = bag_rows(bag, '/sim/truth', _joint('his_motor', 'effort'))
    after = [u for s, u in applied if s >= t_zero]
    assert len(after) > 10 and all(u == 0.0 for u in after)
    assert any(u != 0.0 for s, u in applied if last_cmd < s < t_zero)
    assert any(n == 'sim_rig: rig' and lv == WARN and m == RIG_TIMEOUT
               for n, lv, m in bag_diags(bag))
    rig.restart('controller', rig.start_controller)


# --- 4. a sweep beyond the roll limit --------------------------------------------------------
def test_fvi_sweep_beyond_the_roll_limit_aborts_and_ramps_the_moment_to_zero(
        rig: Loop, tmp_path: Path) -> None:
    """The sweep excites only once the rig, the recorder and the probe all listen
    (min_subscribers 3: nothing it sends is missed), trips its 0.5 deg roll limit and ramps
    the moment to zero. What it sent comes from its own record (raw.npz), the periods from
    the stamps it actually published at (a loaded machine slows its 200 Hz timer)."""
    p = rig.probe
    limit_deg, ramp_s, amplitude = 0.5, 0.5, 10.0
    topics = ('sim/truth', '/diagnostics', 'disturbance/roll_moment', 'fvi/progress')
    rec = rig.start_recorder(tmp_path / 'bag', topics, present=2)
    rx0, t0 = time.monotonic(), rig.now_ns()
    proc = start_node(rig.graph, 'fvi_sweep', params={
        **SIM, 'autostart': True, 'excitation': 'stepped', 'count': 1, 'f_min_hz': 2.1,
        'f_max_hz': 2.1, 'amplitude_nm': amplitude, 'roll_limit_deg': limit_deg,
        'abort_ramp_s': ramp_s, 'ramp_max_s': 1.0, 'settle_min_s': 2.0,
        'measure_min_s': 1.0, 'input_source': 'commanded', 'roll_timeout_s': 2.0,
        'start_timeout_s': 60.0, 'min_subscribers': 3, 'output_dir': str(tmp_path / 'fvi')})
    rig.until('the sweep to abort', lambda: any(
        d.values.get('state') == 'aborted' and d.values.get('output') for d in p.progress
        if d.rx > rx0), 90.0)
    aborted = next(d for d in p.progress if d.rx > rx0 and d.values.get('state') == 'aborted')
    assert aborted.level == ERROR
    assert f'beyond the limit {limit_deg:g} deg' in aborted.values['reason']
    # 'sweep aborted: ...' while ramping, then 'excitation at zero after abort: ...'
    abort_said = ('sweep aborted', 'excitation at zero after abort')
    rig.said('fvi_sweep: sweep', rx0, ERROR, abort_said)
    # What the sweep sent, from its own record: every command it published, stamped.
    with np.load(Path(aborted.values['output']) / 'raw.npz', allow_pickle=False) as raw:
        sent_ns = [int(x) for x in raw['command_t_ns']]     # exact: float64 rounds ns stamps
        sent = np.column_stack([raw['command_t_ns'].astype(float), raw['command_value']])
    k = int(np.flatnonzero(sent[:, 1] != 0.0)[-1])
    assert k + 1 < len(sent) and np.all(sent[k + 1:, 1] == 0.0)
    period_s = float(np.median(np.diff(sent[:, 0]))) / NS    # as published, not as asked
    # The rig applied the last of it: wait until its samples show the zero held a while.
    t_last = sent_ns[-1]
    rig.until('the rig to apply the final zero', lambda: (
        (a := p.truth_array(t_last)).shape[0] > HOLD and np.all(a[-HOLD:, 4] == 0.0)), 10.0)
    rig.graph.stop_node(proc)
    # From the abort a straight line to zero. Back from the first zero, the samples on the
    # line through it: the ramp.
    near = sent[(sent[:, 0] >= sent[k, 0] - 0.3 * ramp_s * NS) & (sent[:, 0] <= sent[k, 0])]
    a, b = np.polyfit((near[:, 0] - sent[k, 0]) / NS, np.abs(near[:, 1]), 1)
    t_end = sent[k, 0] - b / a * NS           # where the line reaches zero
    slope = -a
    i = k
    while i > 0 and abs(abs(sent[i - 1, 1]) - slope * (t_end - sent[i - 1, 0]) / NS) <= \
            0.02 * slope * ramp_s:
        i -= 1
    line = sent[i:k + 1]
    span = (t_end - line[0, 0]) / NS
    # The rig's side: it applied the ramp from its first command to the last non-zero sample.
    truth = p.truth_array(t0)
    t, d, roll = truth[:, 0], truth[:, 4], truth[:, 3]
    moving = np.flatnonzero(d != 0.0)
    assert moving.size > 100, 'the sweep never excited the rig'
    end = moving[-1]
    assert np.all(d[end + 1:] == 0.0) and end + 10 < d.size
    ramp = (t[end] + PERIOD_S * NS - line[0, 0]) / NS
    # The ramp as the rig applied it: from the first sample holding one of the ramp's
    # commands (the rig applies each command exactly) to the first zero.
    ramp_values = set(line[:, 1].tolist())
    start = next(j for j in range(int(np.searchsorted(t, line[0, 0])), end + 1)
                 if d[j] in ramp_values)
    steps = np.abs(np.diff(d[start:end + 2]))
    peak_deg = math.degrees(float(np.max(np.abs(roll))))
    print(f'FVI sweep, roll limit {limit_deg:g} deg: aborted ({aborted.values["reason"]}), '
          f'peak roll {peak_deg:.2f} deg; moment ramped from {abs(line[0, 1]):.2f} N*m to 0 '
          f'over {span:.3f} s as sent (abort_ramp_s {ramp_s:g}, published every '
          f'{1e3 * period_s:.2f} ms), {ramp:.3f} s as the rig applied it')
    # The line starts at the first command after the abort, which a late tick delays: the
    # tolerance is the longest gap between the commands published around it.
    gap_s = float(np.max(np.diff(sent[max(i - 5, 0):k + 2, 0]))) / NS
    assert span == pytest.approx(ramp_s, abs=max(2 * period_s, 1.5 * gap_s))
    assert len(line) >= 0.5 * span / period_s
    assert ramp == pytest.approx(ramp_s, abs=0.1 + gap_s)
    # No step: an instant stop would be |u0|. Each step the rig applied is the ramp's slope
    # times the time between the two commands behind it, at most the longest gap the sweep
    # published with (a loaded machine delays its ticks) and a rig period.
    step_bound = max(0.1 * abs(line[0, 1]), 1.5 * slope * (gap_s + PERIOD_S))
    assert np.max(steps) <= step_bound < 0.5 * abs(line[0, 1])
    assert peak_deg < 3.0 * limit_deg       # without the abort: about 2.7 deg
    assert float(aborted.values['peak_roll_deg']) >= limit_deg
    # The probe matched before the first command: it heard every command the sweep sent.
    heard = {int(s) for s, _ in p.moment if s >= t0}
    assert set(sent_ns) <= heard
    bag = rig.stop_recorder(rec, tmp_path / 'bag')
    recorded = bag_rows(bag, '/disturbance/roll_moment', lambda m: m.wrench.torque.x)
    # (Before the excitation began the sweep published zeros that its record leaves out.)
    assert [s for s, _ in recorded if s >= sent_ns[0]] == sent_ns, \
        'the bag does not hold every command the sweep sent'
    assert recorded[-1][1] == 0.0
    tail = [abs(u) for s, u in recorded if s >= t[start]]
    assert all(b <= a + 1e-12 for a, b in zip(tail, tail[1:]))
    assert any(n == 'fvi_sweep: sweep' and lv == ERROR and m.startswith(abort_said)
               for n, lv, m in bag_diags(bag))
    assert (Path(aborted.values['output']) / 'report.md').is_file()
    rig.wait_running()


# --- 5. the recorder killed ------------------------------------------------------------------
def test_recorder_killed_leaves_a_readable_contiguous_prefix(rig: Loop, tmp_path: Path) -> None:
    p = rig.probe
    chunk_s = 0.2
    topics = ('lvdt/left/raw', 'lvdt/right/raw', 'sim/truth', 'actuator/speed_cmd',
              '/diagnostics')
    rec = rig.start_recorder(tmp_path / 'bag', topics, chunk_interval_s=chunk_s)
    rig.spin(2.0)
    t_kill, _ = rig.kill(rec)
    rig.spin(0.3)
    rig.wait_running()            # the loop does not care
    bag = read_bag(tmp_path / 'bag')
    assert len(bag.damage) == 1 and 'no footer' in str(bag.damage[0]), bag.damage
    last_log = max(m.log_time_ns for m in bag.messages)
    lost_s = (t_kill - last_log) / NS
    counts = {}
    for topic in ('/lvdt/left/raw', '/lvdt/right/raw', '/sim/truth'):
        msgs = bag.on(topic)
        seq = [m.sequence for m in msgs]
        assert len(msgs) > 1.0 / PERIOD_S and all(seq), topic
        # Nothing missing from the first to the last message: publication sequence numbers
        # consecutive, and every sample the probe heard in that span is in the bag.
        gaps = [(a, b) for a, b in zip(seq, seq[1:]) if b != a + 1]
        assert gaps == [], f'{topic}: sequence gaps {gaps[:5]}'
        stamps = [stamp_to_ns(bag.decode(m).header.stamp) for m in msgs]
        assert all(b > a for a, b in zip(stamps, stamps[1:]))
        counts[topic] = len(msgs)
        if topic == '/sim/truth':
            heard = [r[0] for r in p.truth if stamps[0] <= r[0] <= stamps[-1]]
            assert set(heard) <= set(stamps)
            assert len(heard) > 0.9 * len(stamps)
        else:
            side = topic.split('/')[2]
            assert stamps[-1] >= t_kill - int((chunk_s + 0.5) * NS), side
    print(f'recorder killed: bag readable to {lost_s:.3f} s before the kill (chunk_interval_s '
          f'{chunk_s:g} s), {len(bag.messages)} messages, no gaps: '
          f'{", ".join(f"{k} {v}" for k, v in counts.items())}')
    assert lost_s <= chunk_s + 0.1 + SLACK_S        # a chunk, the recorder's 0.1 s tick
    recovered = recover_bag(tmp_path / 'bag', tmp_path / 'recovered')
    again = read_bag(tmp_path / 'recovered')
    assert again.ok and len(again.messages) == len(recovered.messages) == len(bag.messages)
