"""The two rigs the main job runs on, behind one set of steps; and the job's own node.

* :class:`SimRig`: ``sim_rig`` and the loop started by the job; drops through the rig's
  services, the roll from ``sim/truth``; nothing asks a person anything.
* :class:`HardwareRig`: the hardware drivers (``lvdt_left``, ``lvdt_right``, ``motor_drive``,
  ``pressure_sensors``, ``roll_actuator``) with the estimator and controller, started by the
  job or already running (``--attach``, e.g. from a launch file). It never reads
  ``sim/truth``: the roll is ``roll/measured``. A person operates it: preflight checks before
  anything moves (:func:`preflight`), a confirmation before each stage that moves the rig
  (unless ``--yes``), the load dropped (or the held rig let go) by the operator and the drop
  found in the measured roll. Requests to the operator are printed and published as the
  status ``his_experiment: operator`` on ``/diagnostics`` (``request``: rest, hold, drop,
  release or none), so a monitor, or a simulated operator, can follow them.

:func:`safe_stop` is what the job does on any failure or Ctrl-C: a running sweep aborted (its
moment ramps to zero), the controller passive (speed command 0), and on the hardware rig a
wait for the motor to stand still.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from functools import partial
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped
from rclpy.context import Context
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure, JointState
from std_srvs.srv import Trigger

from his_control.core.errors import MessageError
from his_control.core.units import NS
from his_control.orchestration.description import (HARDWARE_FILE, HARDWARE_NODES, LOOP,
                                                   lockstep_rig, start_loop, start_node)
from his_control.orchestration.graph import Graph
from his_control.orchestration.harness import GraphProbe
from his_control.orchestration.operator import StageError
from his_control.resources import config_path
from his_control.ros.msgs import (RefusalLog, diag_status, joint_value, joint_values,
                                  stamp_to_ns, vector_x)

Row = tuple[float, ...]
SIM_NODES = LOOP
OPERATOR_STATUS = 'his_experiment: operator'
#: Rig seconds recorded at rest before each drop.
REST_S = 1.5
DRIVE_STATUS = 'motor_drive: drive'
ACTUATOR_STATUS = 'roll_actuator: actuator'
LVDT_STATUS = ('lvdt_left: sensor', 'lvdt_right: sensor')


@dataclass
class Recording:
    """What the job's own node heard, per topic: (stamp ns, values...)."""

    truth: list[Row] = field(default_factory=list)       # sim: roll, piston, speed, drop
    measured: list[Row] = field(default_factory=list)    # hardware: roll (rad)
    actuator: list[Row] = field(default_factory=list)    # hardware: piston (m), speed
    estimate: list[Row] = field(default_factory=list)
    command: list[Row] = field(default_factory=list)
    pressure: dict[str, list[Row]] = field(default_factory=lambda: {'p1': [], 'p2': []})

    def clear(self) -> None:
        for rows in (self.truth, self.measured, self.actuator, self.estimate, self.command,
                     *self.pressure.values()):
            rows.clear()


class Operator(GraphProbe):
    """The job's node: drives the graph (the harness's GraphProbe: services, parameters,
    the /diagnostics table), hears the loop's topics and speaks to the rig's operator.

    ``rig`` 'sim': the roll from ``sim/truth`` and the rig's services; 'hardware': the roll
    from ``roll/measured``, the piston and motor speed from ``actuator/state``."""

    def __init__(self, ctx: Context, graph: Graph, rig: str = 'sim') -> None:
        super().__init__(ctx, graph, 'his_experiment',
                         ('sim_rig', 'lqr_controller') if rig == 'sim' else ('lqr_controller',))
        self.rig = rig
        self.rec = Recording()
        self.refusals = RefusalLog(self.node.get_logger())   # malformed messages, counted
        sub = self.node.create_subscription
        # A deep queue: the job records every sample even when it is busy for a moment.
        qos = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
        if rig == 'sim':
            sub(JointState, 'sim/truth', self._on_truth, qos)
        else:
            sub(Vector3Stamped, 'roll/measured', self._on_measured, qos)
            sub(JointState, 'actuator/state', self._on_actuator, qos)
        sub(JointState, 'roll/estimate', self._on_estimate, qos)
        sub(JointState, 'actuator/speed_cmd', self._on_command, qos)
        for name in ('p1', 'p2'):
            sub(FluidPressure, f'his/pressure/{name}', self._pressure(name), qos)
        self.fvi: dict[str, str] = {}
        sub(DiagnosticStatus, 'fvi/progress', self._on_fvi, qos)
        self.fvi_abort = self.node.create_client(Trigger, 'fvi_sweep/abort')
        self._diag_pub = self.node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.request = ('none', '', '')       # (request, what to do, stage)
        #: A fault that ends the job ('' when none), checked in every wait (the hardware
        #: rig's drive: :func:`drive_fault`).
        self.guard: Callable[[], str] | None = None

    def _on_truth(self, msg: JointState) -> None:
        try:
            roll, piston, drop = joint_values(msg, ('roll', 'his_piston', 'drop'), 'position')
            speed = joint_value(msg, 'his_motor', 'velocity')
        except MessageError as exc:
            self.refusals.note('sim/truth', exc)
            return
        # roll, piston, motor speed, drop flag
        self.rec.truth.append((stamp_to_ns(msg.header.stamp), roll, piston, speed, drop))

    def _on_measured(self, msg: Vector3Stamped) -> None:
        try:
            roll = vector_x(msg)
        except MessageError as exc:
            self.refusals.note('roll/measured', exc)
            return
        self.rec.measured.append((stamp_to_ns(msg.header.stamp), roll))

    def _on_actuator(self, msg: JointState) -> None:
        try:
            piston = joint_value(msg, 'his_piston', 'position')
            speed = joint_value(msg, 'his_motor', 'velocity')
        except MessageError as exc:
            self.refusals.note('actuator/state', exc)
            return
        self.rec.actuator.append((stamp_to_ns(msg.header.stamp), piston, speed))

    def _on_fvi(self, msg: DiagnosticStatus) -> None:
        self.fvi = {kv.key: kv.value for kv in msg.values}
        self.fvi['message'] = msg.message

    def _on_estimate(self, msg: JointState) -> None:
        try:
            roll, valid = joint_values(msg, ('roll', 'estimate_valid'), 'position')
        except MessageError as exc:
            self.refusals.note('roll/estimate', exc)
            return
        self.rec.estimate.append((stamp_to_ns(msg.header.stamp), roll, valid))

    def _on_command(self, msg: JointState) -> None:
        try:
            speed = joint_value(msg, 'his_motor', 'velocity')
        except MessageError as exc:
            self.refusals.note('actuator/speed_cmd', exc)
            return
        self.rec.command.append((stamp_to_ns(msg.header.stamp), speed))

    def _pressure(self, name: str) -> Callable[[FluidPressure], None]:
        def callback(msg: FluidPressure) -> None:
            self.rec.pressure[name].append((stamp_to_ns(msg.header.stamp),
                                            msg.fluid_pressure))
        return callback

    def ready(self) -> bool:
        """The rig's services (sim) and the parameter services answer."""
        if self.rig == 'sim':
            return super().ready()
        return all(c.services_are_ready() for c in self.params.values())

    @property
    def roll_rows(self) -> list[Row]:
        """(stamp, roll rad, ...) of the rig's roll: the truth (sim) or the measured roll."""
        return self.rec.truth if self.rig == 'sim' else self.rec.measured

    def rig_time_ns(self) -> int:
        """The newest rig time heard (the roll's stamps)."""
        rows = self.roll_rows
        return int(rows[-1][0]) if rows else 0

    def wait_rig_time(self, what: str, t_ns: int) -> None:
        """Wait until the rig's time passes ``t_ns``, as long as it keeps advancing: in lock
        step the rig's pace is the loop's round trip, which a slow or loaded machine
        stretches many times over, so no total is set; a rig whose time stands still for
        30 s ends the job."""
        self.wait(what, lambda: self.rig_time_ns() >= t_ns, 30.0, progress=self.rig_time_ns)

    def estimate_valid(self) -> bool:
        """The newest roll estimate is valid."""
        return bool(self.rec.estimate) and self.rec.estimate[-1][2] > 0.5

    # --- the operator ----------------------------------------------------------------------
    def ask(self, request: str, what: str, stage: str) -> None:
        """Tell the operator what to do now (printed, and on /diagnostics)."""
        self.request = (request, what, stage)
        if request != 'none':
            print(f'[his_experiment] OPERATOR ({stage}): {what}', flush=True)
        self.publish_request()

    def publish_request(self) -> None:
        """The operator status on /diagnostics (also once a second while waiting)."""
        request, what, stage = self.request
        arr = DiagnosticArray()
        arr.header.stamp = self.node.get_clock().now().to_msg()
        arr.status.append(diag_status(OPERATOR_STATUS, 'his_experiment', DiagnosticStatus.OK,
                                      what or 'nothing to do', {'request': request,
                                                                'stage': stage}))
        self._diag_pub.publish(arr)

    def wait(self, what: str, predicate: Callable[[], bool], timeout_s: float,
             progress: Callable[[], object] | None = None) -> None:
        """GraphOperator.wait, publishing the operator status once a second meanwhile."""
        last = [0.0]

        def check() -> bool:
            if time.monotonic() - last[0] >= 1.0:
                last[0] = time.monotonic()
                self.publish_request()
            fault = self.guard() if self.guard is not None else ''
            if fault:
                raise StageError(f'{fault} (while waiting for {what})')
            return predicate()
        super().wait(what, check, timeout_s, progress)


def recent(rows: Sequence[Row], span_ns: int) -> np.ndarray:
    """The rows of the last ``span_ns`` of their own stamps, as an array (N, columns)."""
    if not rows:
        return np.zeros((0, 2))
    t_end = rows[-1][0]
    out = []
    for r in reversed(rows):
        if r[0] < t_end - span_ns:
            break
        out.append(r)
    return np.array(out[::-1], dtype=float)


@dataclass(frozen=True)
class HardwareLimits:
    """What preflight and the operator's steps accept (command line of the job)."""

    rest_std_deg: float = 0.05        # at rest: the roll's spread over the last second
    level_deg: float = 1.0            # level: |roll| within this (the LVDTs agree)
    centre_mm: float = 3.0            # the piston this near its centre
    drop_threshold_deg: float = 0.5   # the drop: the roll leaves its level by this much
    operator_timeout_s: float = 600.0  # wall time the operator has for a step
    preflight_timeout_s: float = 60.0


def at_rest(op: Operator, limits: HardwareLimits, held: bool) -> str:
    """'' when the roll is at rest (level, or ``held`` away from level); else why not."""
    a = recent(op.roll_rows, NS)
    if a.shape[0] < 20:
        return 'too few roll measurements in the last second'
    roll = np.degrees(a[:, 1])
    spread = float(np.std(roll))
    if spread > limits.rest_std_deg:
        return f'the roll moves ({spread:.3f} deg rms over 1 s, at most ' \
               f'{limits.rest_std_deg:g})'
    mean = float(np.mean(roll))
    if not held and abs(mean) > limits.level_deg:
        return f'the rig is not level ({mean:.2f} deg, at most {limits.level_deg:g})'
    if held and abs(mean) < 2 * limits.drop_threshold_deg:
        return f'the rig is not held at an angle ({mean:.2f} deg)'
    return ''


def preflight(op: Operator, limits: HardwareLimits, actuator: bool, held: bool) -> list[str]:
    """What stops the hardware rig from moving now (empty: it may move). ``actuator``: the
    stage needs the roll actuator (a sweep); ``held``: the rig is held at an angle."""
    problems = []
    now = time.monotonic()
    for name in LVDT_STATUS:
        d = op.latest(name)
        if d is None or now - d.rx > 5.0:
            problems.append(f'{name}: no status in the last 5 s')
        elif d.level != 0:
            problems.append(f'{name}: {d.message}')
    if not op.rec.measured:
        problems.append('no roll measurement (roll/measured): the LVDTs do not pair')
    if not op.estimate_valid():
        problems.append('the roll estimate is not valid')
    d = op.latest(DRIVE_STATUS)
    if d is None:
        problems.append('motor_drive: no status')
    else:
        if d.values.get('drive_state') != 'operation_enabled':
            problems.append(f'motor_drive: the drive is {d.values.get("drive_state")}, '
                            'not operation_enabled')
        if d.values.get('fault', 'none') != 'none':
            problems.append(f'motor_drive: fault {d.values.get("fault")}')
    if not op.rec.actuator:
        problems.append('no actuator state (actuator/state)')
    elif abs(op.rec.actuator[-1][1]) > limits.centre_mm / 1000.0:
        problems.append(f'the piston is {1000 * op.rec.actuator[-1][1]:+.2f} mm from its '
                        f'centre (at most {limits.centre_mm:g} mm)')
    if actuator and op.value(ACTUATOR_STATUS, 'lifecycle_state') != 'active':
        problems.append(f'roll_actuator is {op.value(ACTUATOR_STATUS, "lifecycle_state")}, '
                        'not active')
    why = at_rest(op, limits, held)
    if why:
        problems.append(why)
    return problems


def confirm(args: argparse.Namespace, question: str) -> None:
    """Ask the operator to go on (stdin); StageError unless the answer is yes. ``--yes``
    answers for them."""
    if args.yes:
        return
    print(f'[his_experiment] CONFIRM: {question} [yes/no] ', end='', flush=True)
    answer = sys.stdin.readline()
    if not answer:
        raise StageError(f'no answer to "{question}" (stdin closed): --yes runs without '
                         'asking')
    if answer.strip().lower() not in ('y', 'yes'):
        raise StageError(f'the operator said no to "{question}"')


class SimRig:
    """The simulated rig: the job starts ``sim_rig`` and the loop (module doc)."""

    name = 'sim'

    def __init__(self, args: argparse.Namespace, rtf: float) -> None:
        self.args, self.rtf = args, rtf
        self.sim_time = rtf != 1.0

    def nodes(self) -> tuple[str, ...]:
        """The nodes a stage's bag holds the parameters of."""
        return SIM_NODES

    def node_params(self) -> dict[str, object]:
        """Parameters every node the job starts takes (sim time, its executor)."""
        return {'use_sim_time': self.sim_time, **sim_executor(self.sim_time)}

    def start(self, graph: Graph) -> None:
        """Start the five node processes with their config files."""
        common = self.node_params()
        # In sim time the rig runs in lock step with the controller: it waits for the
        # command of each sample, so the graph's latency does not grow with the speed-up.
        rig = lockstep_rig(2.0, self.rtf) if self.sim_time else {}
        start_loop(graph, common=common, rig={**rig, **sim_executor(self.sim_time)},
                   names=('sim_rig', 'lvdt_left', 'lvdt_right'))
        start_estimator(graph, common, None)
        start_node(graph, 'lqr_controller', params={**common, 'autostart': True,
                                                    'mode': 'passive'})

    def wait_up(self, op: Operator) -> None:
        op.wait('sim_rig services and parameters', op.ready, 60.0)
        op.wait('a valid roll estimate', op.estimate_valid, 60.0)

    def fvi_params(self) -> dict[str, object]:
        """The sweep's parameters on this rig (its measured moment: what the rig applied)."""
        return {}

    def at_rest_for_sweep(self, op: Operator, stage: str, closed_loop: str | None) -> None:
        """The rig at rest, the controller passive (open loop) or active with ``preset``."""
        op.set_params('lqr_controller', {'mode': 'passive', **(
            {'design.preset': closed_loop} if closed_loop else {})})
        if closed_loop:
            op.trigger(op.reset)
            op.set_params('lqr_controller', {'mode': 'active'})

    def drop(self, op: Operator, label: str, mode: str, ctrl_mode: str, preset: str,
             duration_s: float, before_drop: Callable[[], None] | None = None) -> int:
        """One drop test through the rig's services; the drop instant (ns)."""
        op.set_params('lqr_controller', {'mode': 'passive', 'design.preset': preset})
        op.set_params('sim_rig', {'drop.mode': mode})
        op.trigger(op.reset)
        t_reset = op.rig_time_ns()
        op.wait_rig_time('the rig and the estimate to settle after a reset', t_reset + NS)
        if before_drop is not None:
            before_drop()
        rest_before_drop(op)
        # An active step engages at the drop (as the paper's figures were measured: the
        # controller active from the drop's sample on, its integral from zero).
        if mode == 'step' and ctrl_mode == 'active':
            op.set_params('lqr_controller', {'mode': 'active'})
        op.rec.clear()
        msg = op.trigger(op.drop)
        op.wait('the drop instant in sim/truth', lambda: any(r[4] > 0.5 for r in op.rec.truth),
                30.0, progress=op.rig_time_ns)
        if mode == 'release' and ctrl_mode == 'active':
            # Engage at the release: held by the crane, an active loop winds its integral up.
            op.set_params('lqr_controller', {'mode': 'active'})
        t0 = int(next(r[0] for r in op.rec.truth if r[4] > 0.5))
        progress(f'  {label}: {msg}; recording {duration_s:.0f} s of rig time')
        op.wait_rig_time(f'{duration_s:.0f} s of rig time after the {label} {mode} drop',
                         int(t0 + duration_s * NS))
        return t0

    def safe_stop(self, op: Operator) -> list[str]:
        return _stop_moving(op, wait_motor=False)


class HardwareRig:
    """The hardware rig, operated by a person (module doc)."""

    name = 'hardware'

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.sim_time = bool(args.sim_time)
        self.limits = HardwareLimits(drop_threshold_deg=args.drop_threshold_deg,
                                     operator_timeout_s=args.operator_timeout_s)

    def nodes(self) -> tuple[str, ...]:
        return ('lvdt_left', 'lvdt_right', 'motor_drive', 'roll_estimator', 'lqr_controller')

    def node_params(self) -> dict[str, object]:
        return {'use_sim_time': self.sim_time, **sim_executor(self.sim_time)}

    def start(self, graph: Graph) -> None:
        """Start the drivers, estimator and controller (nothing with ``--attach``), each with
        its config file, then every ``--params-file`` (node-keyed: device paths and
        calibrations of this rig). The drive and the roll actuator are enabled later, after
        the operator says so."""
        if self.args.attach:
            return
        start_loop(graph, common=self.node_params(), names=HARDWARE_NODES,
                   params={'lqr_controller': {'autostart': True, 'mode': 'passive'}},
                   params_files=[config_path(HARDWARE_FILE), *self.args.params_file])

    def wait_up(self, op: Operator) -> None:
        op.wait('the controller\'s parameters', op.ready, 60.0)
        op.wait('a roll measurement and a valid estimate (both LVDTs read and paired)',
                lambda: bool(op.rec.measured) and op.estimate_valid(), 60.0)
        for node, status in (('motor_drive', DRIVE_STATUS), ('roll_actuator', ACTUATOR_STATUS)):
            op.wait(f'a status of {node}', partial(_heard, op, status), 60.0)
            if op.value(status, 'lifecycle_state') != 'active':
                confirm(self.args, f'enable {node} (configure and activate it)?')
                for transition in ('configure', 'activate'):
                    if op.value(status, 'lifecycle_state') == 'active':
                        break
                    if not op.lifecycle(node, transition) and transition == 'activate':
                        raise StageError(f'{node} refused to {transition}: see its log')
                op.wait(f'{node} active', partial(_active, op, status), 30.0)

        op.guard = partial(drive_fault, op)

    def fvi_params(self) -> dict[str, object]:
        """The sweep's measured moment: the roll actuator's load cell."""
        return {'input_topic': 'disturbance/measured', 'input_joint': 'roll_actuator'}

    def _ready(self, op: Operator, stage: str, held: bool, actuator: bool) -> None:
        """Preflight until it passes (the operator may still be settling the rig)."""
        problems: list[str] = []

        def ok() -> bool:
            problems[:] = preflight(op, self.limits, actuator, held)
            return not problems
        try:
            op.wait(f'preflight of {stage}', ok, self.limits.preflight_timeout_s)
        except StageError:
            raise StageError(f'preflight of {stage} failed: {"; ".join(problems)}') from None

    def _rest(self, op: Operator, stage: str, held: bool) -> None:
        if held:
            op.ask('hold', 'lift the rig to the release angle and hold it there', stage)
        else:
            op.ask('rest', 'take the load off: the rig level and at rest', stage)
        why = ['']

        def still() -> bool:
            why[0] = at_rest(op, self.limits, held)
            return not why[0]
        try:
            op.wait(f'the rig {"held" if held else "at rest"} ({stage})', still,
                    self.limits.operator_timeout_s)
        except StageError:
            raise StageError(f'{stage}: the rig never came to rest: {why[0]}') from None

    def at_rest_for_sweep(self, op: Operator, stage: str, closed_loop: str | None) -> None:
        op.set_params('lqr_controller', {'mode': 'passive', **(
            {'design.preset': closed_loop} if closed_loop else {})})
        self._rest(op, stage, held=False)
        self._ready(op, stage, held=False, actuator=True)
        confirm(self.args, f'{stage}: the roll actuator will shake the rig; go on?')
        if closed_loop:
            op.set_params('lqr_controller', {'mode': 'active'})
        op.ask('none', 'the sweep runs: keep clear of the rig', stage)

    def drop(self, op: Operator, label: str, mode: str, ctrl_mode: str, preset: str,
             duration_s: float, before_drop: Callable[[], None] | None = None) -> int:
        """One drop test, the operator dropping the load (or letting go of the held rig);
        the instant the job saw it (ns: the first measurement that left the level)."""
        stage = f'{mode} drop, {label}'
        held = mode == 'release'
        op.set_params('lqr_controller', {'mode': 'passive', 'design.preset': preset})
        self._rest(op, stage, held)
        self._ready(op, stage, held, actuator=False)
        confirm(self.args, f'{stage}: the controller will be {ctrl_mode}; go on?')
        if before_drop is not None:
            before_drop()
        rest_before_drop(op)
        if mode == 'step' and ctrl_mode == 'active':
            op.set_params('lqr_controller', {'mode': 'active'})
        level = float(np.mean(recent(op.roll_rows, NS // 2)[:, 1]))
        threshold = math.radians(self.limits.drop_threshold_deg)
        t_asked = op.rig_time_ns()
        op.ask('release' if held else 'drop', 'let go of the rig now' if held else
               'drop the load now', stage)
        seen: list[int] = []

        def dropped() -> bool:
            for r in reversed(op.rec.measured[-50:]):
                if abs(r[1] - level) > threshold:
                    seen.append(int(r[0]))
                    return True
            return False
        op.wait(f'the {stage} (the roll leaving {math.degrees(level):.2f} deg by '
                f'{self.limits.drop_threshold_deg:g} deg)', dropped,
                self.limits.operator_timeout_s)
        t0 = min(int(r[0]) for r in op.rec.measured if t_asked <= r[0] <= seen[0] and
                 abs(r[1] - level) > threshold)
        if held and ctrl_mode == 'active':
            op.set_params('lqr_controller', {'mode': 'active'})
        op.ask('none', f'recording {duration_s:.0f} s after the drop: keep clear', stage)
        progress(f'  {label}: drop seen at t={t0 / NS:.3f} s; recording {duration_s:.0f} s')
        op.wait_rig_time(f'{duration_s:.0f} s of rig time after the {stage}',
                         int(t0 + duration_s * NS))
        return t0

    def safe_stop(self, op: Operator) -> list[str]:
        return _stop_moving(op, wait_motor=True)


def rest_before_drop(op: Operator) -> None:
    """:data:`REST_S` of rig time at rest in the recording before the drop: the level the
    drop starts from, and the quiet a detector of the drop in the measured roll needs."""
    op.wait_rig_time(f'{REST_S:g} s at rest before the drop', op.rig_time_ns() + int(REST_S * NS))


def drive_fault(op: Operator) -> str:
    """Why the hardware rig must stop now ('' when it need not): the drive in fault, or
    ``motor_drive`` reporting an ERROR (it has stopped the motor itself)."""
    d = op.latest(DRIVE_STATUS)
    if d is None:
        return ''
    if d.values.get('fault', 'none') != 'none':
        return f'motor_drive: fault {d.values.get("fault")}'
    if d.level == 2:
        return f'motor_drive: {d.message}'
    return ''


def _heard(op: Operator, status: str) -> bool:
    return op.latest(status) is not None


def _active(op: Operator, status: str) -> bool:
    return op.value(status, 'lifecycle_state') == 'active'


def _stop_moving(op: Operator, wait_motor: bool) -> list[str]:
    """Abort a running sweep (the moment ramps to zero) and make the controller passive;
    with ``wait_motor``, until the motor stands still. What was done, line by line."""
    done = []
    op.guard = None         # a fault that stopped the job must not stop its safe stop
    if op.fvi.get('state') in ('waiting', 'running'):
        try:
            if op.fvi_abort.service_is_ready():
                op.trigger(op.fvi_abort)
            op.wait('the sweep\'s moment ramped to zero', lambda: op.fvi.get('state') in (
                'aborted', 'done'), 10.0)
            done.append('sweep aborted: its moment ramped to zero')
        except StageError as exc:
            done.append(f'the sweep did not abort: {exc}')
    try:
        op.set_params('lqr_controller', {'mode': 'passive'})
        done.append('controller passive: speed command 0')
    except StageError as exc:
        done.append(f'the controller did not go passive: {exc}')
    if wait_motor:
        def still() -> bool:
            return bool(op.rec.actuator) and abs(op.rec.actuator[-1][2]) < 0.05
        try:
            op.wait('the motor to stand still', still, 10.0)
            done.append('motor stopped')
        except StageError as exc:
            done.append(f'the motor did not stop: {exc}')
    op.ask('none', 'stopped: ' + '; '.join(done), 'stop')
    return done


def sim_executor(sim_time: bool) -> dict[str, object]:
    """In sim time the loop's nodes spin the single-threaded executor. On the events
    executor the lock-stepped loop runs so much faster that sim time outruns what the
    single-threaded ``fvi_sweep`` can take in of ``sim/truth``, and the sweep aborts ('roll
    measurement lost'). Real time keeps the nodes' default."""
    return {'executor': 'single'} if sim_time else {}


def start_estimator(graph: Graph, common: dict[str, object], model_file: str | None) -> Any:
    """Start roll_estimator (on ``model_file`` if given, else its configured model)."""
    params: dict[str, object] = dict(common)
    if model_file is not None:
        params['model_file'] = model_file
    return start_node(graph, 'roll_estimator', params=params)


def progress(msg: str) -> None:
    """One line of the job's progress."""
    print(f'[his_experiment] {msg}', flush=True)
