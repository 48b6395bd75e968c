"""``fvi_sweep``: forced vibration identification of the rig, a managed (lifecycle) node.

The rig does not move until the node is activated (``configure`` then ``activate``, e.g.
``ros2 lifecycle set /fvi_sweep activate``; ``autostart: true`` does both at start-up).

* configure: checks the parameters and the reference model, subscribes the roll measurement
  (``roll_topic``: Vector3Stamped ``vector.x`` or JointState ``roll_joint``, rad, stamped with
  the measurement time) and, with ``input_source: joint_state``, a measured moment
  (JointState effort of ``input_joint``; with sim_rig: ``sim/truth`` ``roll_actuator``, the
  moment applied). Both reliable with a 1000-deep queue (RECORD_QOS): every sample counts;
* activate: builds the excitation and starts it as soon as a fresh roll sample is there;
  publishes ``disturbance/roll_moment`` (WrenchStamped, ``torque.x`` N·m, STREAM_QOS: half
  a second of reliable history, so a recorder or rig that stalls misses nothing) at
  ``publish_rate_hz`` on the node clock (sim time with ``use_sim_time``);
* each step: ramp in, settle, record whole periods of (moment, roll) by their stamps, estimate
  the point (:mod:`his_control.core.fvi`); at the end: fit and files
  (:func:`his_control.analysis.fvi_report.write_results`) in
  ``<output_dir>/<YYYYmmdd_HHMMSS>/``;
* safety: a roll beyond ``roll_limit_deg``, a lost roll measurement or ``~/abort``
  (std_srvs/Trigger) ramp the moment linearly to zero over ``abort_ramp_s`` and say why (log,
  ``/diagnostics`` ERROR, progress); the measured points are still written. Deactivating is an
  immediate stop: one zero moment, then silence.

For a rig nobody has identified, ``ranging.*`` runs a short probe first and sizes the
sweep's moments (and settle) from it, and ``refine.*`` adds lines around the resonance after
the sweep until it is known within tolerance (:mod:`his_control.core.fvi.stages`); both off
by default. The plan then grows stage by stage, always one plan from one start.

Progress: ``fvi/progress`` (diagnostic_msgs/DiagnosticStatus, STATE_QOS) on every event and
once a second: ``level`` OK / WARN / ERROR, ``message`` the text logged, ``values`` state,
stage (probe, sweep, refine), step, steps, frequency_hz, amplitude_nm, time_left_s, points,
peak_roll_deg, reason, output, resonance_hz, resonance_hz_std, damping_ratio,
damping_ratio_std (the written fit's, standard uncertainties; empty before),
resonance_within_tolerance (the refinement's verdict: yes, no or empty), plan_start_ns and
plan (the excitation that ran, JSON: ``core.fvi.plan_to_json``: every segment so far, the
probe's included, kind ``probe``).
"""
from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecyclePublisher, LifecycleState, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription
from rclpy.timer import Timer
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from his_control.analysis.fvi_report import Results, write_results
from his_control.core.errors import ConfigError, HisControlError, MessageError, SampleError
from his_control.core.fvi import (FviEvent, FviParams, FviSession, build_plan, check_plan,
                                  plan_to_json, probe_plan)
from his_control.core.model_io import PlantModel, load_model
from his_control.core.params import param
from his_control.core.stamp_gate import StampGate
from his_control.resources import config_path
from his_control.ros.lifecycle import ManagedNode
from his_control.ros.msgs import (STATE_QOS, STREAM_QOS, RefusalLog, diag_status, joint_value,
                                  ns_to_stamp, stamp_to_ns, vector_x)
from his_control.ros.params import ParamBinding
from his_control.ros.runner import run_node

#: Measurements: reliable like STATE_QOS, but a deep reader queue. Every sample counts (a
#: window with gaps is lost), and a queue of 10 overflows when the executor falls behind a
#: rig running faster than real time.
RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
ROLL_TYPES = ('vector3', 'joint_state')
#: Parameters the subscriptions are made from: they change only while unconfigured.
_TOPIC_FIELDS = ('roll_topic', 'roll_type', 'roll_joint', 'input_source', 'input_topic',
                 'input_joint')
_LEVELS = {'info': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
           'error': DiagnosticStatus.ERROR}


@dataclass(frozen=True)
class FviSweepParams(FviParams):
    """The node's parameters: the identification's, and its topics, message intake, output
    folder and start-up."""

    future_stamp_tolerance_s: float = param(0.02, 'a roll or moment measurement stamped more '
                                            'than this ahead of the node clock is refused '
                                            '(counted): it would pin the measurement-lost '
                                            'check', lo=0.0, hi=10.0)
    roll_topic: str = param('roll/measured', 'topic of the measured roll')
    roll_type: str = param('vector3', 'vector3: Vector3Stamped vector.x (rad); joint_state: '
                           'JointState position of roll_joint', choices=ROLL_TYPES)
    roll_joint: str = param('roll', 'joint_state roll: the joint name')
    input_topic: str = param('sim/truth', 'measured moment topic (input_source joint_state)')
    input_joint: str = param('roll_actuator', 'measured moment joint (effort, N*m)')
    output_dir: str = param('bags/fvi', 'results go to <output_dir>/<timestamp>/')
    autostart: bool = param(False, 'configure and activate at start-up (no lifecycle '
                            'manager needed); the rig moves at once', read_only=True)


def check_configuration(p: FviSweepParams) -> None:
    """HisControlError (one line) when configure would refuse ``p``: no excitation plan
    fits, the reference model file is missing or malformed, or the results could not be
    written to ``output_dir``."""
    check_plan(p)
    if p.reference_model:
        load_model(config_path(p.reference_model))
    check_output_dir(p.output_dir)


def check_output_dir(path: str) -> None:
    """ConfigError unless ``path`` is (or can be made) a folder this process can write a
    file in: a sweep's results are written at its end, too late to learn that they cannot."""
    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix='.fvi_write_check_'):
            pass
    except OSError as exc:
        raise ConfigError(f'output_dir={path!r} cannot be written: '
                          f'{exc.strerror or exc}') from None


class FviSweepNode(ManagedNode):
    """Runs an :class:`FviSession` on the node clock and converts to and from messages."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('fvi_sweep', **kwargs)
        #: its status on /diagnostics, '<node>: <task>' as diagnostic_updater names them
        self.status_name = f'{self.get_name()}: sweep'
        self.binding = ParamBinding(self, FviSweepParams, on_change=self._check_change)
        # What configure would refuse is refused at start (the process exits with the
        # reason) instead of leaving an idle node that fails later.
        check_configuration(self.binding.value)
        self.session: FviSession | None = None
        self._plan_cache: tuple[object, str] = (None, '')
        self.results: Results | None = None
        self.reference: PlantModel | None = None
        self._pub_moment: LifecyclePublisher | None = None
        self._subs: list[Subscription] = []
        self._timer: Timer | None = None
        self._last_event = 'idle'
        self._level = DiagnosticStatus.OK
        self._refusals = RefusalLog(self.get_logger())
        self._gate = StampGate(self.binding.value.future_stamp_tolerance_s)
        self._ticks = 0
        self.pub_progress = self.create_publisher(DiagnosticStatus, 'fvi/progress', STATE_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', STATE_QOS)
        self.create_service(Trigger, '~/abort', self._on_abort)
        # Unconfigured or inactive (no tick timer) the node still says where it is, once a
        # second, on the steady clock: /diagnostics never goes silent, in sim time too.
        self.create_timer(1.0, self._on_idle_status,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        if self.binding.value.autostart:
            if self.trigger_configure() == TransitionCallbackReturn.SUCCESS:
                self.trigger_activate()

    # --- lifecycle -------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        p = self.binding.value
        try:
            plan = build_plan(p)
            probe = probe_plan(p) if p.ranging.enabled else None
            self.reference = load_model(config_path(p.reference_model)) \
                if p.reference_model else None
            check_output_dir(p.output_dir)
        except HisControlError as exc:
            self.get_logger().error(f'configure refused: {exc}')
            return TransitionCallbackReturn.FAILURE
        self._gate = StampGate(p.future_stamp_tolerance_s)
        both = p.roll_type == 'joint_state' and p.input_source == 'joint_state' and \
            p.roll_topic == p.input_topic
        if p.roll_type == 'vector3':
            self._subs.append(self.create_subscription(
                Vector3Stamped, p.roll_topic, self._on_roll_vector, RECORD_QOS))
        else:
            # One subscription when roll and moment share a topic (sim/truth): half the load.
            self._subs.append(self.create_subscription(
                JointState, p.roll_topic, self._on_both_joint if both else self._on_roll_joint,
                RECORD_QOS))
        if p.input_source == 'joint_state' and not both:
            self._subs.append(self.create_subscription(
                JointState, p.input_topic, self._on_input_joint, RECORD_QOS))
        self._pub_moment = self.create_lifecycle_publisher(
            WrenchStamped, 'disturbance/roll_moment', STREAM_QOS)
        first = '' if probe is None else (
            f'a probe of {probe.lines_hz.size} line(s) at {p.ranging.probe_amplitude_nm:g} '
            f'N*m ({probe.duration_ns / 1e9:.0f} s) sizes ')
        more = '; then refinement passes around the resonance' if p.refine.enabled else ''
        self.get_logger().info(
            f'configured: {first}{p.excitation}, {len(plan.segments)} segment(s), '
            f'{plan.lines_hz.size} line(s) {p.f_min_hz:g}-{p.f_max_hz:g} Hz, '
            f'{plan.duration_ns / 1e9:.0f} s of rig time{" as configured" if first else ""}'
            f'{more}; roll from {p.roll_topic} ({p.roll_type}), limit '
            f'{p.roll_limit_deg:g} deg')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        p = self.binding.value
        try:
            self.session = FviSession(p, roll_source=p.roll_topic,
                                      moment_source=p.input_topic)
        except HisControlError as exc:
            self.get_logger().error(f'activate refused: {exc}')
            return TransitionCallbackReturn.FAILURE
        self.results = None
        self._ticks = 0
        self._timer = self.create_timer(1.0 / p.publish_rate_hz, self._on_tick)
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_now('deactivated')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_now('shut down')
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _stop_now(self, why: str) -> None:
        """Immediate stop: abort the session, one zero moment, no more ticks."""
        s = self.session
        if s is not None and not s.finished:
            now = self.get_clock().now().nanoseconds
            s.abort(now, why, ramp=False)
            if self._pub_moment is not None and self._pub_moment.is_activated:
                self._publish_moment(now, 0.0)
            self._handle(s.drain_events())  # 'stopped' writes the results
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None

    def _release(self) -> None:
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs = []
        if self._pub_moment is not None:
            self.destroy_lifecycle_publisher(self._pub_moment)
            self._pub_moment = None

    def _check_change(self, old: FviSweepParams, new: FviSweepParams) -> None:
        if self.session is not None and self.session.state in ('waiting', 'running',
                                                               'aborting'):
            raise ConfigError('parameters are fixed while a sweep runs: abort or deactivate '
                              'first')
        check_configuration(new)
        changed = [k for k in _TOPIC_FIELDS if getattr(old, k) != getattr(new, k)]
        if changed and self._pub_moment is not None:
            raise ConfigError(f'{", ".join(changed)}: the subscriptions are made at configure; '
                              'clean up first')

    # --- inputs ----------------------------------------------------------------------------
    def _on_roll_vector(self, msg: Vector3Stamped) -> None:
        try:
            value = vector_x(msg)
        except MessageError as exc:
            self._refusals.note(f'roll on {self.binding.value.roll_topic}', exc)
            return
        self._roll(stamp_to_ns(msg.header.stamp), value)

    def _on_roll_joint(self, msg: JointState) -> None:
        try:
            value = joint_value(msg, self.binding.value.roll_joint, 'position')
        except MessageError as exc:
            self._refusals.note(f'roll on {self.binding.value.roll_topic}', exc)
            return
        self._roll(stamp_to_ns(msg.header.stamp), value)

    def _on_both_joint(self, msg: JointState) -> None:
        self._on_input_joint(msg)  # the moment first: its window closes with this stamp too
        self._on_roll_joint(msg)

    def _fresh(self, t_ns: int, what: str) -> bool:
        """False (counted, logged) for a stamp too far ahead of the node clock: one such
        sample would pin the newest-measurement time, and the lost-measurement abort with it."""
        try:
            self._gate.check(t_ns, self.get_clock().now().nanoseconds)
        except SampleError as exc:
            self._refusals.note(what, exc)
            return False
        return True

    def _roll(self, t_ns: int, roll: float) -> None:
        if self.session is None or self.session.state == 'idle':
            return
        if not self._fresh(t_ns, f'roll on {self.binding.value.roll_topic}'):
            return
        self.session.on_roll(t_ns, roll)
        self._handle(self.session.drain_events())

    def _on_input_joint(self, msg: JointState) -> None:
        if self.session is None:
            return
        try:
            value = joint_value(msg, self.binding.value.input_joint, 'effort')
        except MessageError as exc:
            self._refusals.note(f'moment on {self.binding.value.input_topic}', exc)
            return
        t_ns = stamp_to_ns(msg.header.stamp)
        if not self._fresh(t_ns, f'moment on {self.binding.value.input_topic}'):
            return
        self.session.on_input(t_ns, value)
        self._handle(self.session.drain_events())

    def _on_abort(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        s = self.session
        if s is None or s.state not in ('waiting', 'running'):
            res.success, res.message = False, 'no sweep is running'
            return res
        s.abort(self.get_clock().now().nanoseconds, 'operator request (~/abort)')
        self._handle(s.drain_events())
        res.success, res.message = True, f'aborting: the moment ramps to zero over ' \
            f'{self.binding.value.abort_ramp_s:g} s'
        return res

    # --- the excitation --------------------------------------------------------------------
    def _on_tick(self) -> None:
        s = self.session
        now = self.get_clock().now().nanoseconds
        if s is None or now <= 0:
            return  # sim time: no /clock yet
        if s.state == 'idle':
            s.start(now)
        if self._pub_moment is not None:
            # The rig (and whoever else must hear the sweep) matched before the first
            # non-zero moment; one gone mid-sweep aborts it with the ramp.
            s.set_subscribers(self._pub_moment.get_subscription_count())
        was_finished = s.finished
        u = s.command(now)
        if not was_finished:
            self._publish_moment(now, u)  # the last one published is the final zero
        self._handle(s.drain_events())
        self._ticks += 1
        if self._ticks % max(1, int(round(self.binding.value.publish_rate_hz))) == 0:
            self._publish_progress()

    def _publish_moment(self, t_ns: int, u: float) -> None:
        msg = WrenchStamped()
        msg.header.stamp = ns_to_stamp(t_ns)
        msg.header.frame_id = 'roll_actuator'
        msg.wrench.torque.x = float(u)
        if self._pub_moment is not None:
            self._pub_moment.publish(msg)

    def _handle(self, events: list[FviEvent]) -> None:
        log = self.get_logger()
        for ev in events:
            # One call site per severity: rclpy refuses a second severity from the same line.
            if ev.level == 'error':
                log.error(ev.message)
            elif ev.level == 'warn':
                log.warning(ev.message)
            else:
                log.info(ev.message)
            self._last_event = ev.message
            self._level = max(self._level, _LEVELS[ev.level]) if ev.kind != 'started' \
                else DiagnosticStatus.OK
            if ev.kind == 'done':
                self._write('')
            elif ev.kind == 'stopped':
                self._write(f'aborted: {self.session.reason if self.session else ""}')
        if events:
            self._publish_progress()

    def _write(self, note: str) -> None:
        """Write the run folder once (points, raw series, model, plot, report)."""
        s = self.session
        if s is None or self.results is not None:
            return
        p = self.binding.value
        folder = Path(p.output_dir) / datetime.now().strftime('%Y%m%d_%H%M%S')
        n = 1
        while folder.exists():
            folder = Path(p.output_dir) / f'{datetime.now().strftime("%Y%m%d_%H%M%S")}_{n}'
            n += 1
        try:
            self.results = write_results(folder, s.points, p, self.reference, s, note)
        except (HisControlError, OSError) as exc:
            self.get_logger().error(f'results not written: {exc}')
            return
        fit = self.results.fit
        if self.results.refused:
            # Nothing identified is claimed: the sweep's points are kept, its model is not.
            self._last_event = f'model refused, no model.yaml: {self.results.refused}'
            self._level = DiagnosticStatus.ERROR
            self.get_logger().error(f'{self._last_event} (see {folder}/report.md)')
        elif self.results.model is not None and fit is not None:
            m = self.results.model
            res = self.results.resonance
            known = '' if res is None else (
                f'; resonance {res.f_hz:.5g} Hz +/- {100 * res.wn_rel:.2g} %, damping '
                f'{res.zeta:.4g} +/- {100 * res.zeta_rel:.2g} % (standard uncertainties)')
            self.get_logger().info(
                f'identified num {[float(f"{c:.6g}") for c in m.tf.num]} den '
                f'{[float(f"{c:.6g}") for c in m.tf.den]} ({m.output_unit} per '
                f'{m.input_unit}); fit error {100 * fit.rms_rel_error:.2f} % rms{known}')
        self.get_logger().info(f'results in {folder}')
        self._publish_progress()

    def _on_idle_status(self) -> None:
        if self._timer is not None:
            return              # active: the tick publishes the progress once a second
        if self.session is not None:
            self._publish_progress()
            return
        state = self.lifecycle_state
        status = diag_status(self.status_name, 'fvi_sweep', DiagnosticStatus.OK,
                             f'idle ({state}): the rig is not excited',
                             {'state': state, 'malformed_messages': self._refusals.malformed})
        self._publish_status(status)

    def _publish_status(self, status: DiagnosticStatus) -> None:
        self.pub_progress.publish(status)
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status.append(status)
        self.pub_diag.publish(arr)

    def _plan_text(self, s: FviSession) -> str:
        """The session's plan as JSON, made again only when the plan is another object."""
        if self._plan_cache[0] is not s.plan:
            self._plan_cache = (s.plan, plan_to_json(s.plan))
        return self._plan_cache[1]

    def _publish_progress(self) -> None:
        s = self.session
        if s is None:
            return
        pr = s.progress()
        level = DiagnosticStatus.ERROR if pr.state in ('aborting', 'aborted') else self._level
        res = self.results.resonance if self.results is not None else None
        verdict = s.planner.converged
        values: dict[str, object] = {
            'state': pr.state, 'stage': pr.stage, 'step': pr.segment, 'steps': pr.segments,
            'frequency_hz': f'{pr.f_hz:.6g}' if math.isfinite(pr.f_hz) else 'multisine',
            'amplitude_nm': f'{pr.amplitude_nm:.6g}', 'time_left_s': f'{pr.time_left_s:.1f}',
            'points': pr.points, 'peak_roll_deg': f'{pr.peak_roll_deg:.4f}',
            'reason': pr.reason, 'malformed_messages': self._refusals.malformed,
            'stamps_refused_future': self._gate.counts['future'],
            'model_refused': self.results.refused if self.results is not None else '',
            'output': str(self.results.folder) if self.results is not None else '',
            'resonance_hz': '' if res is None else f'{res.f_hz:.8g}',
            'resonance_hz_std': '' if res is None else f'{res.f_std_hz:.3g}',
            'damping_ratio': '' if res is None else f'{res.zeta:.8g}',
            'damping_ratio_std': '' if res is None else f'{res.zeta_std:.3g}',
            'resonance_within_tolerance': '' if verdict is None else
            ('yes' if verdict else 'no'),
            # What ran, for an offline analysis of a recording (his_control.analysis.fvi_bag):
            # the plan and the instant it started on the node clock (ns; empty before).
            'plan_start_ns': '' if s.plan_start_ns is None else str(s.plan_start_ns),
            'plan': self._plan_text(s)}
        status = diag_status(self.status_name, 'fvi_sweep', level, self._last_event, values)
        self._publish_status(status)


def main(args: list[str] | None = None) -> None:
    """Run ``fvi_sweep`` until Ctrl-C or shutdown."""
    run_node('fvi_sweep', FviSweepNode, args, default_executor='single')
