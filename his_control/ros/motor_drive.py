"""``motor_drive``: the HIS actuator's motor drive on the real rig, a managed (lifecycle) node.

Applies ``actuator/speed_cmd`` (JointState 'his_motor' velocity, rad/s) to a servo drive
through a backend of :mod:`his_control.io` (``backend: canopen``, a CiA 402 drive in profile
velocity mode; ``analog``, a +-10 V input through an IIO DAC) and publishes the drive's
feedback as ``actuator/state``, as ``sim_rig`` does on the simulated rig. Its own safety
rules, whatever the controller sends, are :class:`his_control.core.drive_guard.DriveGuard`'s:
command timeout, speed clamp, travel limits with a braking zone from the drive's own
position, e-stop latch, stamp checks.

Lifecycle:

* configure: build the backend, open it and check the drive answers (a DriveError: FAILURE,
  the reason logged and on ``/diagnostics``; the node stays unconfigured and alive, configure
  may be retried; with ``autostart`` a refused configuration, e.g. an unreadable EDS, exits
  2 instead); then the drive is polled every tick and ``actuator/state`` published, inactive
  too;
* activate: refused while the e-stop is latched or the drive reports a problem; else enable
  (CiA 402 operation enabled, speed 0 first); only commands received from then on move it;
* deactivate, shutdown, error, Ctrl-C/SIGTERM (:meth:`MotorDriveNode.stop`, which the runner
  calls): quick stop, then disable; cleanup (and error, shutdown, stop) closes the backend.

Each tick (``control_rate_hz``, steady clock): poll; a problem in the feedback, the drive
leaving operation enabled, or any backend exception stops the motor for a fault (quick stop +
disable, ERROR on ``/diagnostics``). The node stays active but stopped until the fault is
gone and it is re-activated: deactivate + activate (a fault that clears itself: heartbeat,
PDOs), or ``~/fault_reset`` + activate (a latched drive fault, an EMCY). ``~/fault_reset``
resets the drive's fault and leaves it disabled: an active node goes inactive, so that only an
explicit activate powers the motor again.

E-stop: ``actuator/estop`` (std_msgs/Bool) true, or ``~/estop`` (std_srvs/Trigger), latches it
(quick stop at once); ``~/reset_estop`` clears it, refused while the topic's last value is
true; an enabled drive is enabled again and moves on the next fresh command.
"""
from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass
from typing import Any, Iterable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rclpy.timer import Timer
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from his_control.core.drive_guard import Decision, DriveGuard, DriveGuardParams
from his_control.core.errors import ConfigError, HisControlError, MessageError, SampleError
from his_control.core.params import Params, nested, param, to_flat
from his_control.io.analog_drive import AnalogDrive, AnalogDriveConfig
from his_control.io.canopen_drive import CanopenDrive, CanopenDriveConfig
from his_control.io.drive import ENABLED_STATES, DriveFeedback, DriveIdentity, MotorDrive
from his_control.ros.lifecycle import OutputNode
from his_control.ros.msgs import (STATE_QOS, STREAM_QOS, RefusalLog, diag_status, joint_state,
                                  joint_velocity, ns_to_stamp, stamp_to_ns)
from his_control.ros.params import ParamBinding
from his_control.ros.runner import run_node

BACKENDS = ('canopen', 'analog')
#: The diagnostics status name.
STATUS_NAME = 'motor_drive: drive'
#: A fault's reason stops growing at this length (a drive that keeps adding problems).
FAULT_TEXT_MAX = 1000


@dataclass(frozen=True)
class CanopenParams(Params):
    """:class:`CanopenDriveConfig`'s fields as parameters (``canopen.*``); the same names and
    defaults (a test keeps them equal), its own checks run at start."""

    eds_path: str = param('drives/cia402_velocity.eds', 'EDS file of the drive (relative: '
                          'the package config folder)')
    node_id: int = param(1, 'CANopen node id of the drive', lo=1, hi=127)
    interface: str = param('socketcan', 'python-can interface: socketcan on the rig; virtual '
                           'or socketcand for the simulated drive')
    channel: str = param('can0', 'python-can channel (socketcand: the hub\'s channel)')
    bitrate: int = param(500_000, 'CAN bit rate (bit/s)', lo=1, hi=10_000_000)
    host: str = param('127.0.0.1', 'socketcand only: the server\'s host')
    port: int = param(29536, 'socketcand only: the server\'s port', lo=1, hi=65535)
    counts_per_rev: float = param(4096.0, 'position counts per motor revolution', lo=0.0,
                                  lo_open=True, hi=1e9)
    velocity_units_per_rad_s: float = param(0.0, 'drive velocity units per rad/s (0: '
                                            'position counts per second)', lo=0.0, hi=1e9)
    current_a_per_unit: float = param(0.0, 'A per unit of 0x6078 (0: per mille of the rated '
                                      'current 0x6075)', lo=0.0, hi=1e6)
    torque_nm_per_unit: float = param(0.0, 'N*m per unit of 0x6077 (0: per mille of the '
                                      'rated torque 0x6076)', lo=0.0, hi=1e6)
    heartbeat_period_ms: int = param(100, 'the drive\'s producer heartbeat (0x1017)', lo=1,
                                     hi=65535)
    heartbeat_timeout_s: float = param(0.5, 'no heartbeat for this long: a fault (longer '
                                       'than the period)', lo=0.0, lo_open=True, hi=60.0)
    host_node_id: int = param(127, 'node id of the host\'s own heartbeat, which the drive '
                              'watches (not the drive\'s node_id)', lo=1, hi=127)
    host_heartbeat_period_ms: int = param(100, 'the host\'s heartbeat period', lo=1,
                                          hi=65535)
    host_heartbeat_timeout_ms: int = param(300, 'the drive quick-stops the motor when the '
                                           'host\'s heartbeat is missing this long (0x1016; '
                                           'more than twice the period; 0: the drive does '
                                           'not watch the host, unsafe)', lo=0, hi=65535)
    tpdo_period_ms: int = param(10, 'event timer of the feedback TPDOs', lo=1, hi=65535)
    pdo_timeout_s: float = param(0.1, 'no feedback TPDO for this long: a fault (longer than '
                                 'the period)', lo=0.0, lo_open=True, hi=60.0)
    sdo_timeout_s: float = param(0.3, 'SDO answer timeout at configure', lo=0.0,
                                 lo_open=True, hi=60.0)
    vendor_id: int = param(-1, 'expected 0x1018:01 (-1: any drive)', lo=-1, hi=0xFFFFFFFF)
    product_code: int = param(-1, 'expected 0x1018:02 (-1: any drive)', lo=-1,
                              hi=0xFFFFFFFF)

    def config(self) -> CanopenDriveConfig:
        """The backend's configuration (ConfigError with its reason)."""
        return CanopenDriveConfig.from_mapping(to_flat(self))


@dataclass(frozen=True)
class AnalogParams(AnalogDriveConfig):
    """:class:`AnalogDriveConfig`'s fields as parameters (``analog.*``); its cross-field
    checks run only when the analog backend is chosen (the defaults name no device)."""

    def check(self) -> None:
        return

    def config(self) -> AnalogDriveConfig:
        """The backend's configuration, checked (ConfigError with the reason)."""
        return AnalogDriveConfig(**{f.name: getattr(self, f.name)
                                    for f in dataclasses.fields(AnalogDriveConfig)})


@dataclass(frozen=True)
class MotorDriveParams(DriveGuardParams):
    """Parameters of ``motor_drive``: the guard's limits, the backend and its settings."""

    backend: str = param('canopen', 'canopen: CiA 402 over CANopen; analog: +-10 V through '
                         'an IIO DAC', choices=BACKENDS, read_only=True)
    rig_file: str = param('rig.yaml', 'rig description file (relative paths are looked up in '
                          'the package config folder): the defaults of lead_m_per_rev, '
                          'travel_limit_m and max_speed_rad_s; read at start', read_only=True)
    autostart: bool = param(False, 'configure and activate at start (the motor is enabled; '
                            'it moves on the first command)', read_only=True)
    control_rate_hz: float = param(200.0, 'the drive is polled and commanded at this rate',
                                   lo=1.0, hi=2000.0, read_only=True)
    resend_period_s: float = param(0.05, 'the speed in force is sent again at least this '
                                   'often (a keep-alive for a lost frame); a new command or a '
                                   'change is sent at once. 0: only those (a lock-stepped '
                                   'simulated rig steps once per command)', lo=0.0, hi=10.0,
                                   read_only=True)
    enable_timeout_s: float = param(1.0, 'activate fails when the drive is not enabled '
                                    'within this', lo=0.0, lo_open=True, hi=30.0)
    fault_reset_timeout_s: float = param(1.0, '~/fault_reset fails when the drive is still in '
                                         'fault after this', lo=0.0, lo_open=True, hi=30.0)
    canopen: CanopenParams = nested(CanopenParams, read_only=True)
    analog: AnalogParams = nested(AnalogParams, read_only=True)

    def check(self) -> None:
        super().check()
        self.backend_config()      # the chosen backend's own checks, at start

    def backend_config(self) -> CanopenDriveConfig | AnalogDriveConfig:
        try:
            return self.canopen.config() if self.backend == 'canopen' else self.analog.config()
        except ConfigError as exc:
            raise ConfigError(f'{self.backend}.{exc}') from None

    def guard_params(self) -> DriveGuardParams:
        return DriveGuardParams(**{f.name: getattr(self, f.name)
                                   for f in dataclasses.fields(DriveGuardParams)})


def _kind(problem: str) -> str:
    """What a problem is, without its changing figures: 'PDO overdue', 'EMCY 0x2310',
    'drive in fault', 'heartbeat lost'."""
    return problem.split(':')[0].split(' (')[0]


def make_drive(p: MotorDriveParams) -> MotorDrive:
    """The backend ``p.backend`` names, not opened."""
    config = p.backend_config()
    if isinstance(config, CanopenDriveConfig):
        return CanopenDrive(config)
    return AnalogDrive(config)


class MotorDriveNode(OutputNode):
    """Converts messages, asks the :class:`DriveGuard`, drives the backend."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('motor_drive', **kwargs)
        self.binding = ParamBinding(self, MotorDriveParams, on_change=self._on_params,
                                    rig_node='motor_drive')
        p = self.binding.value
        self.guard = DriveGuard(p.guard_params())
        self.drive: MotorDrive | None = None
        self.identity: DriveIdentity | None = None
        self.feedback: DriveFeedback | None = None
        self.drive_enabled = False   # the node holds the drive enabled (or e-stopped)
        self.fault = ''              # why the motor is stopped for a fault ('' none)
        self.faults = 0              # times the motor was stopped for a fault
        self.problem = ''            # the last configure / activate / backend refusal
        self.last = Decision(0.0, 'not_enabled', 0.0)
        self.sent_rad_s = 0.0
        self._sent_ns = 0
        self._published_ns: int | None = None
        self._refusals = RefusalLog(self.get_logger())
        self._tick: Timer | None = None
        # The drive's feedback is polled and published by the tick and, on a drive that
        # reports by events, from the drive's thread (_on_feedback_event): one at a time.
        self._feedback_lock = threading.Lock()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._steady = steady
        self.pub_state = self.create_publisher(JointState, 'actuator/state', STREAM_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', STATE_QOS)
        # Heard in every state: an e-stop before configure is latched too.
        self.create_subscription(JointState, 'actuator/speed_cmd', self._on_command, STATE_QOS)
        self.create_subscription(Bool, 'actuator/estop', self._on_estop, STATE_QOS)
        self.create_service(Trigger, '~/estop', self._on_estop_service)
        self.create_service(Trigger, '~/reset_estop', self._on_reset_estop)
        self.create_service(Trigger, '~/fault_reset', self._on_fault_reset)
        # On the steady clock: never silent when sim time stalls.
        self.create_timer(1.0, self._on_diagnostics, clock=steady)
        if p.autostart:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                if self._config_refused:
                    raise ConfigError(f'autostart: configure failed: {self.problem}')
                # A drive that does not answer (yet): alive, configure may be retried.
            else:
                self.trigger_activate()

    _config_refused = False

    # --- lifecycle ------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        p = self.binding.value
        now = time.monotonic_ns()
        drive: MotorDrive | None = None
        self._config_refused = False
        try:
            drive = make_drive(p)
            self.identity = drive.open(now)
            self.feedback = drive.poll(time.monotonic_ns())
        except HisControlError as exc:
            self._config_refused = isinstance(exc, ConfigError)
            if drive is not None:
                self._close(drive)
            self.problem = f'configure failed: {exc}'
            self.get_logger().error(self.problem)
            return TransitionCallbackReturn.FAILURE
        self.drive = drive
        self.problem = ''
        self.fault = ''
        self._armed()
        self._tick = self.create_timer(1.0 / p.control_rate_hz, self._on_tick,
                                       clock=self._steady)
        # A drive that reports by events (CANopen TPDOs) says when a feedback set is in:
        # actuator/state goes out at once, not up to a tick later.
        drive.set_listener(self._on_feedback_event)
        self.get_logger().info(f'configured: {self.identity.description}')
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        p = self.binding.value
        drive = self.drive
        if drive is None:
            return TransitionCallbackReturn.FAILURE
        refusal = ''
        if self.guard.estop_latched:
            refusal = f'e-stop latched ({self.guard.estop_reason}): ~/reset_estop first'
        else:
            try:
                fb = drive.poll(time.monotonic_ns())
                self.feedback = fb
                if fb.problems:
                    refusal = f'the drive reports {"; ".join(fb.problems)} (a latched ' \
                        'drive fault: ~/fault_reset first)'
                else:
                    drive.enable(time.monotonic_ns(), p.enable_timeout_s)
            except HisControlError as exc:
                refusal = str(exc)
        if refusal:
            self.problem = f'activate refused: {refusal}'
            self.get_logger().error(self.problem)
            self._halt(drive)
            return TransitionCallbackReturn.FAILURE
        self.guard.clear_command()     # only commands from now on move the motor
        self.drive_enabled = True
        self.fault = ''
        self.problem = ''
        self.sent_rad_s = 0.0
        self.get_logger().info('active: the drive is enabled and follows actuator/speed_cmd')
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.drive is not None:
            self._halt(self.drive)
        return super().on_deactivate(state)

    def _release(self) -> None:
        if self._tick is not None:
            self.destroy_timer(self._tick)
            self._tick = None
        if self.drive is not None:
            self.drive.set_listener(None)
        drive, self.drive = self.drive, None
        if drive is not None:
            self._halt(drive)
            self._close(drive)

    def _halt(self, drive: MotorDrive) -> None:
        """Quick stop, then disable; each tried, a failure logged (best effort)."""
        self.drive_enabled = False
        self.sent_rad_s = 0.0
        now = time.monotonic_ns()
        for step in (drive.quick_stop, drive.disable):
            try:
                step(now)
            except HisControlError as exc:
                self.get_logger().error(f'{step.__name__} failed: {exc}')

    def _close(self, drive: MotorDrive) -> None:
        try:
            drive.close()
        except HisControlError as exc:
            self.get_logger().error(f'close failed: {exc}')

    def _on_params(self, old: MotorDriveParams, new: MotorDriveParams) -> None:
        if new.guard_params() != old.guard_params():
            self.guard.set_params(new.guard_params())

    # --- faults ---------------------------------------------------------------------------
    def _stop_for_fault(self, reason: str) -> None:
        """Stop the motor (quick stop + disable) and stay stopped until re-activated."""
        new = not self.fault
        if new:
            self.faults += 1
            self.get_logger().error(f'motor stopped for a fault: {reason}')
            self.fault = reason
        if self.drive is not None:
            self._halt(self.drive)
        if new:
            # Said at once, not at the next 1 Hz status (diagnostic_updater's force_update):
            # a supervisor waiting for the ERROR hears it with the stop.
            self._on_diagnostics()
        else:
            self._add_to_fault(reason.split('; '))

    def _add_to_fault(self, problems: Iterable[str]) -> None:
        """Problems seen after the stop join its reason, each kind once (a drive's state
        change and its EMCY come in either order; the first alone would hide the other), and
        are said at once."""
        added = [p for p in problems
                 if p and len(self.fault) < FAULT_TEXT_MAX and _kind(p) not in self.fault]
        if added:
            self.fault = '; '.join([self.fault, *added])
            self.get_logger().error(f'while stopped for a fault: {"; ".join(added)}')
            self._on_diagnostics()

    # --- inputs ---------------------------------------------------------------------------
    def _on_command(self, msg: JointState) -> None:
        try:
            speed = joint_velocity(msg, 'his_motor')
            self.guard.offer(speed, stamp_to_ns(msg.header.stamp),
                             self.get_clock().now().nanoseconds, time.monotonic_ns())
        except (MessageError, SampleError) as exc:
            self._refusals.note('speed command', exc)   # never applied
            return
        self._command()

    def _estop_now(self) -> None:
        self.last = Decision(0.0, 'estop', 0.0, self.last.piston_m)
        if self.drive is not None and self.drive_enabled:
            self.get_logger().warning(f'e-stop ({self.guard.estop_reason}): quick stop')
            self.sent_rad_s = 0.0
            try:
                self.drive.quick_stop(time.monotonic_ns())
            except HisControlError as exc:
                self._stop_for_fault(f'quick stop at e-stop failed: {exc}')

    def _on_reset_estop(self, _req: Trigger.Request,
                        res: Trigger.Response) -> Trigger.Response:
        was = self.guard.estop_latched
        res.success, res.message = self.guard.reset_estop()
        if res.success and was and self.drive is not None and self.drive_enabled \
                and not self.fault:
            try:
                self.drive.enable(time.monotonic_ns(), self.binding.value.enable_timeout_s)
                res.message += ': the drive is enabled again (moves on a fresh command)'
            except HisControlError as exc:
                self._stop_for_fault(f'enable after the e-stop reset failed: {exc}')
                res.message += f', but the drive did not enable: {exc}'
        self.get_logger().info(f'~/reset_estop: {res.message}')
        return res

    def _on_fault_reset(self, _req: Trigger.Request,
                        res: Trigger.Response) -> Trigger.Response:
        drive = self.drive
        if drive is None:
            res.success, res.message = False, 'not configured'
            return res
        try:
            drive.fault_reset(time.monotonic_ns(), self.binding.value.fault_reset_timeout_s)
            fb = drive.poll(time.monotonic_ns())
        except HisControlError as exc:
            res.success, res.message = False, f'fault reset failed: {exc}'
            return res
        self.feedback = fb
        if fb.problems:
            res.success, res.message = False, f'still: {"; ".join(fb.problems)}'
            return res
        self.fault = ''
        self.problem = ''
        if self.lifecycle_state == 'active':
            self.trigger_deactivate()     # disabled until an explicit activate
        res.success, res.message = True, 'fault reset: the drive is disabled; activate to ' \
            'enable it'
        self.get_logger().info(f'~/fault_reset: {res.message}')
        return res

    # --- the drive ------------------------------------------------------------------------
    def _on_tick(self) -> None:
        drive = self.drive
        if drive is None:
            return
        now = time.monotonic_ns()
        with self._feedback_lock:
            try:
                fb: DriveFeedback | None = drive.poll(now)
            except HisControlError as exc:
                fb = None
                self.problem = f'poll failed: {exc}'
            if fb is not None:
                self.feedback = fb
                self._publish_state(fb, now)
        if fb is None:
            if self.drive_enabled:
                self._stop_for_fault(self.problem)
            return
        if self.problem.startswith('poll failed'):
            self.problem = ''         # the backend answers again
        if self.fault:
            self._add_to_fault(fb.problems)
        elif self.drive_enabled:
            if fb.problems:
                self._stop_for_fault('; '.join(fb.problems))
            elif fb.state not in ENABLED_STATES and not self.guard.estop_latched:
                self._stop_for_fault(f'the drive left operation enabled: {fb.state}')
        self._command(tick=True)

    def _on_feedback_event(self) -> None:
        """The drive's thread: a feedback set is in; publish it now unless the tick is at it
        (then it does). Faults are the tick's to judge."""
        if not self._feedback_lock.acquire(blocking=False):
            return
        try:
            drive = self.drive
            if drive is None or not self.context.ok():
                return
            now = time.monotonic_ns()
            fb = drive.poll(now)
            self.feedback = fb
            self._publish_state(fb, now)
        except Exception as exc:  # noqa: BLE001 (the drive's thread must not die; the tick
            # polls again and reports)
            self.get_logger().debug(f'feedback event: {exc}')
        finally:
            self._feedback_lock.release()

    def _command(self, tick: bool = False) -> None:
        """Decide and, with the drive enabled and healthy, send the speed: on a command at
        once; on a tick only when the speed changed (a timeout, the braking zone) or the last
        frame is older than ``resend_period_s`` (0: never on a tick)."""
        fb = self.feedback
        steady = time.monotonic_ns()
        decision = self.guard.decide(
            self.get_clock().now().nanoseconds, steady,
            fb.position_rad if fb is not None else None,
            enabled=self.drive_enabled, fault=bool(self.fault))
        self.last = decision
        drive = self.drive
        if drive is None or not self.drive_enabled or self.fault or self.guard.estop_latched:
            return
        if tick and decision.speed_rad_s == self.sent_rad_s and self._sent_ns:
            resend = self.binding.value.resend_period_s
            if resend == 0.0 or steady - self._sent_ns < resend * 1e9:
                return
        try:
            drive.set_velocity(decision.speed_rad_s, steady)
            self.sent_rad_s = decision.speed_rad_s
            self._sent_ns = steady
        except HisControlError as exc:
            self._stop_for_fault(f'set_velocity failed: {exc}')

    def _publish_state(self, fb: DriveFeedback, now: int) -> None:
        """``actuator/state`` once per new feedback, stamped on the node clock when it came."""
        if fb.stamp_ns == self._published_ns:
            return
        self._published_ns = fb.stamp_ns
        g = self.guard.params
        age = max(0, now - fb.stamp_ns)
        stamp = max(1, self.get_clock().now().nanoseconds - age)
        effort = [fb.torque_nm, 0.0] if fb.torque_nm is not None else []
        self.pub_state.publish(joint_state(
            stamp, ['his_motor', 'his_piston'], [fb.position_rad, g.piston_m(fb.position_rad)],
            [fb.velocity_rad_s, g.piston_speed_m_s(fb.velocity_rad_s)], effort))

    # --- diagnostics ----------------------------------------------------------------------
    def _on_diagnostics(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = ns_to_stamp(self.get_clock().now().nanoseconds)
        arr.status.append(self.status())
        self.pub_diag.publish(arr)

    def status(self) -> DiagnosticStatus:
        """The ``motor_drive: drive`` status: ERROR when stopped for a fault (or the drive
        unusable), WARN when stopped for the timeout or the e-stop, OK otherwise."""
        p = self.binding.value
        fb = self.feedback
        g = self.guard
        d = self.last
        problems = list(fb.problems) if fb is not None and self.drive is not None else []
        state = self.lifecycle_state
        if self.fault:
            level, message = DiagnosticStatus.ERROR, f'motor stopped for a fault: {self.fault}'
        elif self.problem:
            level, message = DiagnosticStatus.ERROR, self.problem
        elif problems:
            level, message = DiagnosticStatus.ERROR, 'drive problem: ' + '; '.join(problems)
        elif g.estop_latched:
            level, message = DiagnosticStatus.WARN, f'e-stop latched ({g.estop_reason}): ' \
                'motor stopped'
        elif state == 'active' and d.reason == 'timeout':
            level, message = DiagnosticStatus.WARN, 'no fresh speed command: motor stopped'
        elif state == 'active':
            level, message = DiagnosticStatus.OK, f'active: {d.reason}'
        else:
            level, message = DiagnosticStatus.OK, f'{state}: drive disabled'
        age = g.command_age_s(time.monotonic_ns())
        values: dict[str, object] = {
            'backend': p.backend, 'lifecycle_state': state,
            'identity': self.identity.description if self.identity else 'not configured',
            'drive_state': fb.state if fb is not None else 'unknown',
            'problems': '; '.join(problems) or 'none',
            'fault': self.fault or 'none', 'faults': self.faults,
            'reason': d.reason, 'requested_rad_s': f'{d.requested_rad_s:.4f}',
            'sent_rad_s': f'{self.sent_rad_s:.4f}',
            'command_age_s': 'none' if age is None else f'{age:.3f}',
            'clamps': g.clamps,
            'estop_latched': g.estop_latched, 'estop_input': g.estop_input,
            'estop_reason': g.estop_reason or 'none',
            'commands_accepted': g.accepted,
            'malformed_messages': self._refusals.malformed,
            'commands_refused': self._refusals.refused}
        values.update({f'refused_{k}': v for k, v in g.gate.counts.items()})
        values.update({f'decisions_{k}': v for k, v in g.counts.items()})
        if fb is not None:
            values['motor_position_rad'] = f'{fb.position_rad:.4f}'
            values['motor_velocity_rad_s'] = f'{fb.velocity_rad_s:.4f}'
            values['piston_m'] = f'{g.params.piston_m(fb.position_rad):.5f}'
            if fb.current_a is not None:
                values['current_a'] = f'{fb.current_a:.3f}'
            if fb.torque_nm is not None:
                values['torque_nm'] = f'{fb.torque_nm:.3f}'
        last_error = self._refusals.take_last()
        if last_error and level == DiagnosticStatus.OK:
            level, message = DiagnosticStatus.WARN, last_error
        hardware = self.identity.values.get('bus', p.backend) if self.identity else p.backend
        return diag_status(STATUS_NAME, hardware, level, message, values)


def main(args: list[str] | None = None) -> None:
    """Run ``motor_drive`` until Ctrl-C or shutdown."""
    run_node('motor_drive', MotorDriveNode, args)
