"""``roll_actuator``: the rig's roll actuator and its load cell, a managed (lifecycle) node.

Applies ``disturbance/roll_moment`` (geometry_msgs/WrenchStamped ``torque.x``, N·m: the FVI
sweep's excitation and the drop tests' moment) through a Linux IIO DAC channel
(``zero_offset_v + moment / nm_per_v`` volts), with an optional enable line, under its own
rules (:class:`his_control.core.roll_actuator.MomentGuard`): command timeout (no fresh
command: zero moment), moment limit (clamped, counted), stamp checks (future, stale, out of
order, unstamped: refused and counted, never written), an e-stop latch (``actuator/estop``
std_msgs/Bool, ``~/estop``; cleared by ``~/reset_estop``). Publishes the load cell's moment
(an IIO ADC channel, ``nm_per_v``, ``offset_v``; checked as every sensor is) on
``disturbance/measured`` as sensor_msgs/JointState, joint ``roll_actuator``, effort in N·m,
stamped at the grid instant of its read (:class:`GridSampler`: the instants the LVDT
drivers stamp): what ``fvi_sweep`` takes with ``input_source: joint_state``,
``input_topic: disturbance/measured``. ``/diagnostics``: ``roll_actuator: actuator`` and
``roll_actuator: load_cell``, once a second on the steady clock.

Lifecycle:

* configure: open the DAC (it must exist and take a write), write zero moment and power it
  up, open the enable line (off) and the load cell (it must read); a DriveError or
  ConfigError is FAILURE with the reason (logged, on ``/diagnostics``), the node stays
  unconfigured and alive. Then the load cell is read and published in every state;
* activate: refused while the e-stop is latched; else the enable line on, and only commands
  received from then on move the actuator;
* deactivate, shutdown, error, Ctrl-C/SIGTERM (:meth:`RollActuatorNode.stop`): the moment
  ramps to zero over ``stop_ramp_s`` (0: a step), the enable line off; cleanup, error,
  shutdown and stop release the devices. A failed DAC write stops the actuator for a fault
  (zero tried, the enable off, ERROR) until it is activated again.
"""
from __future__ import annotations

import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rclpy.timer import Timer
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from his_control.core.errors import ConfigError, HisControlError, MessageError, SampleError
from his_control.core.params import to_flat
from his_control.core.roll_actuator import (MomentDecision, MomentGuard, RollActuatorParams,
                                            load_cell_fault_text, ramp_to_zero)
from his_control.core.sample_checks import (RateMeter, SampleChecker, sensor_values,
                                            summary_level)
from his_control.core.units import NS
from his_control.io.iio import IioReader
from his_control.io.iio_out import EnableLine, IioDacWriter
from his_control.ros.grid_sampler import GridSampler
from his_control.ros.lifecycle import OutputNode
from his_control.ros.msgs import (STATE_QOS, STREAM_QOS, RefusalLog, diag_status, joint_state,
                                  ns_to_stamp, stamp_to_ns, torque_x)
from his_control.ros.params import ParamBinding
from his_control.ros.runner import run_node

#: The diagnostics status names.
ACTUATOR_STATUS = 'roll_actuator: actuator'
LOAD_CELL_STATUS = 'roll_actuator: load_cell'
#: The joint of the measured moment, and the frame of the commands.
JOINT = 'roll_actuator'
_START_ONLY = ('autostart', 'control_rate_hz', 'dac.', 'enable.', 'load_cell.enabled',
               'load_cell.device_dir', 'load_cell.channel', 'load_cell.sample_rate_hz')


class RollActuatorNode(OutputNode):
    """Converts messages, asks the :class:`MomentGuard`, writes the DAC, reads the cell."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('roll_actuator', **kwargs)
        self.binding = ParamBinding(self, RollActuatorParams, on_change=self._on_params)
        p = self.binding.value
        self.guard = MomentGuard(p)
        self.dac: IioDacWriter | None = None
        self.enable: EnableLine | None = None
        self.load_cell: IioReader | None = None
        self.checker: SampleChecker | None = None
        self.rate = RateMeter(1.0)
        self.cell_read_errors = 0
        self.following = False       # active: the DAC follows the commands
        self.fault = ''              # why the actuator is stopped for a fault ('' none)
        self.faults = 0
        self.problem = ''            # the last configure / activate refusal
        self.last = MomentDecision(0.0, 'inactive', 0.0)
        self.written_nm = 0.0        # the moment the DAC holds (as written)
        self.written_v: float | None = None
        self.writes = 0
        self._timers: list[Timer] = []
        self._sampler: GridSampler | None = None
        self._refusals = RefusalLog(self.get_logger())
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.pub_measured = self.create_publisher(JointState, 'disturbance/measured',
                                                  STREAM_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', STATE_QOS)
        # Heard in every state: an e-stop before configure is latched too.
        self.create_subscription(WrenchStamped, 'disturbance/roll_moment', self._on_command,
                                 STATE_QOS)
        self.create_subscription(Bool, 'actuator/estop', self._on_estop, STATE_QOS)
        self.create_service(Trigger, '~/estop', self._on_estop_service)
        self.create_service(Trigger, '~/reset_estop', self._on_reset_estop)
        self.create_timer(1.0, self._publish_diagnostics, clock=self._steady)
        if p.autostart and self.trigger_configure() == TransitionCallbackReturn.SUCCESS:
            # A device that cannot be used (yet): alive and unconfigured, the reason on
            # /diagnostics; configure may be retried.
            self.trigger_activate()

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    # --- lifecycle ------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        p = self.binding.value
        try:
            self._open(p)
        except HisControlError as exc:
            self._release()
            self.problem = f'configure failed: {exc}'
            self.get_logger().error(self.problem)
            self._publish_diagnostics()
            return TransitionCallbackReturn.FAILURE
        self.problem = ''
        self.fault = ''
        self._armed()
        self._timers.append(self.create_timer(1.0 / p.control_rate_hz, self._command,
                                              clock=self._steady))
        if self.load_cell is not None:
            lc = p.load_cell
            self._sampler = GridSampler(self, int(round(NS / lc.sample_rate_hz)),
                                        self._on_sample)
            self._timers.append(self.create_timer(
                min(0.05, max(0.005, lc.dropout_timeout_s / 4.0)), self._on_poll))
        self.get_logger().info(f'configured: DAC {self.dac.source if self.dac else "?"}, '
                               f'load cell {self.load_cell.source if self.load_cell else "off"}')
        return super().on_configure(state)

    def _open(self, p: RollActuatorParams) -> None:
        """The devices, checked; DriveError or ConfigError with the reason."""
        d = p.dac
        self.dac = IioDacWriter(d.device_dir, d.channel, bits=d.bits, signed=d.signed,
                                min_v=d.min_v, max_v=d.max_v)
        self._write(0.0)
        self.dac.set_powerdown(False)
        if p.enable.path:
            self.enable = EnableLine(p.enable.path, active_low=p.enable.active_low)
            self.enable.set(False)
        lc = p.load_cell
        if lc.enabled:
            reader = IioReader(lc.device_dir, lc.channel)
            try:
                reader.read_volts()
            except SampleError as exc:
                raise ConfigError(f'load cell: {exc}') from None
            self.load_cell = reader
            self.checker = SampleChecker(lc.limits(), lc.scale().to_value, self._now_ns())

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.dac is None:
            return TransitionCallbackReturn.FAILURE
        if self.guard.estop_latched:
            self.problem = (f'activate refused: e-stop latched ({self.guard.estop_reason}): '
                            '~/reset_estop first')
            self.get_logger().error(self.problem)
            return TransitionCallbackReturn.FAILURE
        try:
            self._write(0.0)
            if self.enable is not None:
                self.enable.set(True)
        except HisControlError as exc:
            self.problem = f'activate refused: {exc}'
            self.get_logger().error(self.problem)
            self._halt()
            return TransitionCallbackReturn.FAILURE
        self.guard.clear_command()     # only commands from now on move the actuator
        self.following = True
        self.fault = ''
        self.problem = ''
        self.get_logger().info('active: the DAC follows disturbance/roll_moment')
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._halt()
        return super().on_deactivate(state)

    def _halt(self) -> None:
        """Ramp (or step) to zero moment, then the enable off; each tried, failures logged."""
        p = self.binding.value
        was_following = self.following
        self.following = False
        if self.dac is not None:
            step_s = 1.0 / p.control_rate_hz
            ramp = ramp_to_zero(self.written_nm if was_following else 0.0, p.stop_ramp_s,
                                step_s)
            try:
                for i, moment in enumerate(ramp):
                    if i:
                        time.sleep(step_s)
                    self._write(moment)
            except HisControlError as exc:
                self.get_logger().error(f'zero moment on stop failed: {exc}')
        if self.enable is not None:
            try:
                self.enable.set(False)
            except HisControlError as exc:
                self.get_logger().error(f'enable off failed: {exc}')

    def _release(self) -> None:
        self._halt()
        for timer in self._timers:
            self.destroy_timer(timer)
        self._timers = []
        if self._sampler is not None:
            self._sampler.destroy()
            self._sampler = None
        self.dac = None
        self.enable = None
        self.load_cell = None

    def _on_params(self, old: RollActuatorParams, new: RollActuatorParams) -> None:
        before, after = to_flat(old), to_flat(new)
        frozen = [k for k in after if after[k] != before[k] and k.startswith(_START_ONLY)]
        if frozen:
            raise ConfigError(f'{", ".join(frozen)} take effect only at start: restart '
                              f'{self.get_name()}')
        self.guard.set_params(new)
        if self.checker is not None and new.load_cell != old.load_cell:
            self.checker.set_limits(new.load_cell.limits(), new.load_cell.scale().to_value)

    # --- the DAC --------------------------------------------------------------------------
    def _write(self, moment_nm: float) -> None:
        """Write a moment (N*m, already limited) to the DAC if its code changes; DriveError."""
        dac = self.dac
        if dac is None:
            return
        volts = self.guard.volts(moment_nm)
        if dac.code(volts) != dac.last_raw or self.written_v is None:
            self.written_v = dac.write_volts(volts)
            self.writes += 1
        self.written_nm = moment_nm

    def _command(self) -> None:
        """Decide and, active and healthy, write."""
        decision = self.guard.decide(self._now_ns(), time.monotonic_ns(),
                                     self.following and not self.fault)
        self.last = decision
        if not self.following or self.fault:
            return
        try:
            self._write(decision.moment_nm)
        except HisControlError as exc:
            self._stop_for_fault(f'DAC write failed: {exc}')

    def _stop_for_fault(self, reason: str) -> None:
        if not self.fault:
            self.faults += 1
            self.get_logger().error(f'roll actuator stopped for a fault: {reason}')
        self.fault = reason
        self.following = False
        try:
            self._write(0.0)
        except HisControlError:
            pass    # the write that failed: nothing more to do than to say so
        if self.enable is not None:
            try:
                self.enable.set(False)
            except HisControlError as exc:
                self.get_logger().error(f'enable off failed: {exc}')

    # --- inputs ---------------------------------------------------------------------------
    def _on_command(self, msg: WrenchStamped) -> None:
        try:
            moment = torque_x(msg, JOINT)
            self.guard.offer(moment, stamp_to_ns(msg.header.stamp), self._now_ns(),
                             time.monotonic_ns())
        except (MessageError, SampleError) as exc:
            self._refusals.note('roll moment', exc)    # never written
            return
        self._command()

    def _estop_now(self) -> None:
        """Zero moment at once (a step, not the ramp)."""
        if self.following:
            self.get_logger().warning(f'e-stop ({self.guard.estop_reason}): zero moment')
        self._command()

    def _on_reset_estop(self, _req: Trigger.Request,
                        res: Trigger.Response) -> Trigger.Response:
        res.success, res.message = self.guard.reset_estop()
        if res.success and self.following:
            res.message += ': follows a fresh command'
        self.get_logger().info(f'~/reset_estop: {res.message}')
        return res

    # --- the load cell --------------------------------------------------------------------
    def _on_sample(self, instant: int, now: int) -> None:
        reader, checker = self.load_cell, self.checker
        if reader is None or checker is None:
            return
        before = checker.state
        try:
            volts = reader.read_volts()
        except SampleError as exc:
            self.cell_read_errors += 1
            checker.unreadable(str(exc), now)
        else:
            self.rate.add(now)
            verdict = checker.update(volts, now)
            if verdict.value is not None:
                self.pub_measured.publish(joint_state(instant, [JOINT], [], [],
                                                      [verdict.value]))
        self._cell_changed(before)

    def _on_poll(self) -> None:
        if self.checker is not None:
            before = self.checker.state
            self.checker.poll(self._now_ns())
            self._cell_changed(before)

    def _cell_changed(self, before: str) -> None:
        """Report a change of the load cell's state at once."""
        checker = self.checker
        if checker is None or checker.state == before:
            return
        if checker.fault is not None:
            self.get_logger().warning(f'load cell: {checker.state}', throttle_duration_sec=1.0)
        self._publish_diagnostics()

    # --- diagnostics ----------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = ns_to_stamp(self._now_ns())
        arr.status.extend([self.actuator_status(), self.load_cell_status()])
        self.pub_diag.publish(arr)

    def actuator_status(self) -> DiagnosticStatus:
        """ERROR when stopped for a fault or unusable, WARN when stopped for the timeout or
        the e-stop, OK otherwise."""
        p = self.binding.value
        g = self.guard
        d = self.last
        state = self.lifecycle_state
        if self.fault:
            level, message = DiagnosticStatus.ERROR, f'stopped for a fault: {self.fault}'
        elif self.problem:
            level, message = DiagnosticStatus.ERROR, self.problem
        elif g.estop_latched:
            level, message = DiagnosticStatus.WARN, f'e-stop latched ({g.estop_reason}): ' \
                'zero moment'
        elif self.following and d.reason == 'timeout':
            level, message = DiagnosticStatus.WARN, 'no fresh moment command: zero moment'
        elif self.following:
            level, message = DiagnosticStatus.OK, f'active: {d.reason}'
        else:
            level, message = DiagnosticStatus.OK, f'{state}: not following commands'
        age = g.command_age_s(time.monotonic_ns())
        dac = self.dac
        values: dict[str, object] = {
            'lifecycle_state': state, 'reason': d.reason,
            'requested_nm': f'{d.requested_nm:.4f}', 'moment_nm': f'{self.written_nm:.4f}',
            'dac_volts': 'none' if self.written_v is None else f'{self.written_v:.5f}',
            'dac_raw': 'none' if dac is None or dac.last_raw is None else dac.last_raw,
            'dac_writes': self.writes,
            'dac_write_errors': dac.write_errors if dac is not None else 0,
            'command_age_s': 'none' if age is None else f'{age:.3f}',
            'max_moment_nm': p.max_moment_nm, 'clamps': g.clamps,
            'estop_latched': g.estop_latched, 'estop_input': g.estop_input,
            'estop_reason': g.estop_reason or 'none',
            'enable': 'none' if self.enable is None else self.enable.source,
            'fault': self.fault or 'none', 'faults': self.faults,
            'commands_accepted': g.accepted,
            'malformed_messages': self._refusals.malformed,
            'commands_refused': self._refusals.refused}
        values.update({f'refused_{k}': v for k, v in g.gate.counts.items()})
        values.update({f'decisions_{k}': v for k, v in g.counts.items()})
        last_error = self._refusals.take_last()
        if last_error and level == DiagnosticStatus.OK:
            level, message = DiagnosticStatus.WARN, last_error
        hardware = dac.source if dac is not None else p.dac.device_dir
        return diag_status(ACTUATOR_STATUS, hardware, level, message, values)

    def load_cell_status(self) -> DiagnosticStatus:
        """The load cell: ERROR naming the fault while it stops publishing."""
        lc = self.binding.value.load_cell
        checker = self.checker
        if not lc.enabled:
            return diag_status(LOAD_CELL_STATUS, 'none', DiagnosticStatus.OK,
                               'load cell disabled', {})
        if checker is None or self.load_cell is None:
            return diag_status(LOAD_CELL_STATUS, lc.device_dir, DiagnosticStatus.OK,
                               f'{self.lifecycle_state}: not read', {'channel': lc.channel})
        level, message = summary_level(
            checker, lambda fault: load_cell_fault_text(fault, lc, checker.last_problem))
        values = sensor_values(checker, self.rate.rate_hz(self._now_ns()), 'nm')
        values.update({'channel': lc.channel, 'iio_read_errors': self.cell_read_errors,
                       'late_reads': self._sampler.late_reads if self._sampler else 0})
        return diag_status(LOAD_CELL_STATUS, self.load_cell.source,
                           {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
                            'ERROR': DiagnosticStatus.ERROR}[level], message, values)


def main(args: list[str] | None = None) -> None:
    """Run ``roll_actuator`` until Ctrl-C or shutdown."""
    run_node('roll_actuator', RollActuatorNode, args)
