"""``lqr_controller``: LQR motor-speed commands from the roll estimate (a managed node).

Lifecycle: *unconfigured* -> configure (load the model, design the gains) -> *inactive*
(publishes nothing) -> activate -> *active* (publishes ``actuator/speed_cmd``). Even when
active it only drives the motor in ``mode: active``; ``passive`` commands zero (actuator held).
With ``autostart: true`` it configures and activates itself (still in the configured mode).

Subscribes ``roll/estimate`` (JointState: 'roll', 'estimate_valid', 'x1'..'xn') and
``actuator/state`` (JointState 'his_piston' position, m). Publishes ``actuator/speed_cmd``
(JointState 'his_motor' velocity, rad/s), stamped when it is issued (one time line for the
regular commands and the watchdog's stops; the age of the estimate behind a command is the
watchdog's business and is reported on ``/diagnostics``). With ``publish_command_source``
also ``actuator/speed_cmd/source`` (sensor_msgs/TimeReference: header.stamp = the command's
stamp, time_ref = the stamp of the estimate it used, i.e. of the LVDT samples), for latency
measurement (``bench/bench_loop.py``). Service ``~/set_active``
(std_srvs/SetBool) switches the mode. A preset or model change redesigns the gains and swaps
them whole; a design that fails is refused.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecyclePublisher, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from sensor_msgs.msg import JointState, TimeReference
from std_msgs.msg import Header
from std_srvs.srv import SetBool

from his_control.core.controller import Command, LqrController, LqrControllerParams
from his_control.core.errors import ConfigError, HisControlError, MessageError, SampleError
from his_control.core.lqr import design_lqr
from his_control.core.model_io import load_model
from his_control.core.rate import FrequencyStatus
from his_control.core.stamp_gate import StampGate
from his_control.resources import config_path
from his_control.ros.lifecycle import ManagedNode
from his_control.ros.msgs import (LATEST_QOS, STATE_QOS, STREAM_QOS, RefusalLog, diag_status,
                                  joint_state, joint_value, joint_values, ns_to_stamp,
                                  rate_status, stamp_to_ns)
from his_control.ros.params import ParamBinding
from his_control.ros.runner import run_node


class LqrControllerNode(ManagedNode):
    """Converts messages, calls :class:`LqrController`, publishes the command it returns."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('lqr_controller', **kwargs)
        #: its status on /diagnostics, '<node>: <task>' as diagnostic_updater names them
        self.status_name = f'{self.get_name()}: controller'
        self.declare_parameter('autostart', False, ParameterDescriptor(
            read_only=True, description='configure and activate at start (in the configured '
            'mode: passive holds the actuator); otherwise wait for the lifecycle requests'))
        self.declare_parameter('publish_command_source', False, ParameterDescriptor(
            read_only=True, description='also publish actuator/speed_cmd/source: the stamp '
            'of the estimate behind each command (latency measurement)'))
        self.pub_source: Publisher | None = None
        self.controller: LqrController | None = None
        self.pub_cmd: LifecyclePublisher | None = None
        self._model_text = ''
        self._last_cmd = Command(0.0, 'stale')
        # The one stamp gate: estimates older than estimate_max_age_s on arrival are dropped
        # (never turned into a command), and no input may be stamped ahead of the clock.
        self._estimate_gate = StampGate(0.02, max_age_s=0.05)
        self._actuator_gate = StampGate(0.02)
        self._gate_params: LqrControllerParams | None = None
        self._refusals = RefusalLog(self.get_logger())
        self._wanted: dict[int, tuple[str, ...]] = {}
        self._age: list[float] = []           # estimate age at command time, s, per period
        self._rate: FrequencyStatus | None = None    # commands published (made below)
        self.binding = ParamBinding(self, LqrControllerParams, on_change=self._redesign,
                                    rig_node='lqr_controller')
        self._rate = FrequencyStatus(self.binding.value.rate_check)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', STATE_QOS)
        # On the steady clock: /diagnostics must not go silent when sim time stalls (no
        # /clock yet, or the clock source gone).
        self.create_timer(1.0, self._on_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._configure_error = ''
        if self.get_parameter('autostart').value:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                # At start-up a configuration that cannot work is refused (exit 2).
                raise ConfigError(f'autostart: configure failed: {self._configure_error}')
            self.trigger_activate()

    # --- lifecycle ------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        p = self.binding.value
        try:
            self.controller = self._build(p)
        except HisControlError as exc:
            self._configure_error = str(exc)
            self.get_logger().error(f'configure failed: {exc}')
            return TransitionCallbackReturn.FAILURE
        self.pub_cmd = self.create_lifecycle_publisher(JointState, 'actuator/speed_cmd',
                                                       STREAM_QOS)
        self._subs = [
            # The newest estimate only: a backlog is never worked through.
            self.create_subscription(JointState, 'roll/estimate', self._on_estimate,
                                     LATEST_QOS),
            self.create_subscription(JointState, 'actuator/state', self._on_actuator,
                                     STATE_QOS)]
        self._srv = self.create_service(SetBool, '~/set_active', self._on_set_active)
        if self.get_parameter('publish_command_source').value:
            self.pub_source = self.create_publisher(TimeReference, 'actuator/speed_cmd/source',
                                                    STREAM_QOS)
        self._watchdog = self.create_timer(0.02, self._on_watchdog)
        d = self.controller.design
        self.get_logger().info(
            f'designed {d.preset} LQR: K = {np.round(d.K, 3).tolist()} ({d.model.units} '
            f'units, states {list(d.model.state_names)}); mode {p.mode}')
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.controller is not None:
            # What came in while inactive (the integral, the last inputs) is not the loop
            # this activation closes: start from nothing.
            self.controller.reset()
        self._last_cmd = Command(0.0, 'stale')
        self._age.clear()
        self.get_logger().info(f'active: publishing commands (mode {self.binding.value.mode})')
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._publish(Command(0.0, 'passive'), self.get_clock().now().nanoseconds)
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.pub_cmd is not None and self.pub_cmd.is_activated:
            self._publish(Command(0.0, 'passive'), self.get_clock().now().nanoseconds)
        self._teardown()
        return super().on_shutdown(state)

    def _teardown(self) -> None:
        if self.pub_cmd is None:
            return
        for sub in self._subs:
            self.destroy_subscription(sub)
        self.destroy_service(self._srv)
        self.destroy_timer(self._watchdog)
        self.destroy_lifecycle_publisher(self.pub_cmd)
        if self.pub_source is not None:
            self.destroy_publisher(self.pub_source)
            self.pub_source = None
        self.pub_cmd = None
        self.controller = None

    # --- design and parameters ------------------------------------------------------------
    def _build(self, p: LqrControllerParams) -> LqrController:
        path = config_path(p.model_file)
        model = load_model(path)
        self._model_text = path.read_text()
        return LqrController(p, design_lqr(model.si(), p.design))

    def _redesign(self, old: LqrControllerParams, new: LqrControllerParams) -> None:
        if self.controller is None:
            return   # not configured: the new values are used at configure
        if new.design != old.design or new.model_file != old.model_file:
            model = load_model(config_path(new.model_file))
            design = design_lqr(model.si(), new.design)     # ModelError refuses the change
            if design.K_si.shape != self.controller.design.K_si.shape:
                raise ConfigError('the new model has another order: reconfigure the node')
            self.controller.swap(new, design)
            self.get_logger().info(f'gains redesigned ({new.design.preset}): '
                                   f'K = {np.round(design.K, 3).tolist()}')
        else:
            self.controller.swap(new, self.controller.design)
        if new.mode != old.mode:
            self.get_logger().info(f'mode {old.mode} -> {new.mode}')
        if self._rate is not None:
            self._rate.set_params(new.rate_check)

    def _on_set_active(self, req: SetBool.Request, res: SetBool.Response) -> SetBool.Response:
        mode = 'active' if req.data else 'passive'
        result = self.set_parameters([Parameter('mode', value=mode)])[0]
        res.success = result.successful
        res.message = f'mode {mode}' if result.successful else result.reason
        return res

    # --- inputs ---------------------------------------------------------------------------
    def _gates(self, p: LqrControllerParams) -> None:
        """Keep the stamp gates on the current parameters (they may change at run time)."""
        if p is not self._gate_params:
            self._gate_params = p
            self._estimate_gate = _regate(self._estimate_gate, p.future_stamp_tolerance_s,
                                          p.estimate_max_age_s)
            self._actuator_gate = _regate(self._actuator_gate, p.future_stamp_tolerance_s,
                                          None)

    def _on_actuator(self, msg: JointState) -> None:
        if self.controller is None:
            return
        self._gates(self.controller.params)
        try:
            piston = joint_value(msg, 'his_piston', 'position')
            stamp = stamp_to_ns(msg.header.stamp)
            self._actuator_gate.check(stamp, self.get_clock().now().nanoseconds)
            self.controller.offer_piston(piston, stamp)
        except (MessageError, SampleError) as exc:
            self._refusals.note('actuator state', exc)

    def _on_estimate(self, msg: JointState) -> None:
        if self.controller is None:
            return
        self._gates(self.controller.params)
        n = self.controller.design.K_si.size - 2
        wanted = self._wanted.get(n)
        if wanted is None:
            wanted = self._wanted[n] = ('estimate_valid', *(f'x{i + 1}' for i in range(n)))
        stamp = stamp_to_ns(msg.header.stamp)
        now = self.get_clock().now().nanoseconds
        try:
            values = joint_values(msg, wanted, 'position', frame='base_link')
            self._estimate_gate.check(stamp, now)
        except (MessageError, SampleError) as exc:
            # Ignored: no command from it (the watchdog stops the motor if none follow).
            self._refusals.note('roll estimate', exc)
            return
        cmd = self.controller.on_estimate(stamp, values[0] > 0.5, np.array(values[1:]))
        self._age.append((now - stamp) / 1e9)
        self._publish(cmd, now)
        if self.pub_source is not None and self.pub_cmd is not None and \
                self.pub_cmd.is_activated:
            self.pub_source.publish(TimeReference(
                header=Header(stamp=ns_to_stamp(now)),
                time_ref=msg.header.stamp, source='roll/estimate'))

    def _on_watchdog(self) -> None:
        if self.controller is None:
            return
        now = self.get_clock().now().nanoseconds
        cmd = self.controller.watchdog(now)
        if cmd is not None:
            if self._last_cmd.status != 'stale':
                self.get_logger().warning('estimate stale: motor commanded to stop')
            self._publish(cmd, now)

    def _publish(self, cmd: Command, stamp_ns: int) -> None:
        self._last_cmd = cmd
        if self.pub_cmd is None or not self.pub_cmd.is_activated:
            return
        self.pub_cmd.publish(joint_state(stamp_ns, ['his_motor'], [0.0], [cmd.speed_rad_s],
                                         [0.0]))
        if self._rate is not None:
            self._rate.tick()

    def _on_diagnostics(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = ns_to_stamp(self.get_clock().now().nanoseconds)
        c = self.controller
        if c is None:
            status = diag_status(self.status_name, 'lqr_controller', DiagnosticStatus.OK,
                                 'not configured', {})
        else:
            cmd = self._last_cmd
            level = DiagnosticStatus.OK
            message = f'{c.params.mode}: {cmd.status}'
            if cmd.status in ('stale', 'invalid', 'no_actuator'):
                level = DiagnosticStatus.WARN if c.params.mode == 'passive' else \
                    DiagnosticStatus.ERROR
                message = {'stale': 'estimate stale: motor stopped',
                           'invalid': 'estimate flagged invalid: motor stopped',
                           'no_actuator': 'no piston position: motor stopped'}[cmd.status]
            values: dict[str, object] = {
                'mode': c.params.mode, 'preset': c.design.preset,
                'gains_design_units': np.round(c.design.K, 4).tolist(),
                'gains_si': np.round(c.design.K_si, 4).tolist(),
                'last_command_rad_s': f'{cmd.speed_rad_s:.3f}',
                'roll_integral_rad_s': f'{c.integral:.5f}',
                'lifecycle_active': bool(self.pub_cmd is not None and
                                         self.pub_cmd.is_activated)}
            if self._age:
                ages = np.array(self._age)
                values['estimate_age_median_ms'] = f'{1e3 * np.median(ages):.2f}'
                values['estimate_age_max_ms'] = f'{1e3 * np.max(ages):.2f}'
                self._age.clear()
            values.update(c.count)
            values.update({
                'estimates_dropped_stale': self._estimate_gate.counts['stale'],
                'estimates_refused_future': self._estimate_gate.counts['future'],
                'estimates_refused_unstamped': self._estimate_gate.counts['unstamped'],
                'actuator_states_refused': self._actuator_gate.refused,
                'malformed_messages': self._refusals.malformed})
            last_error = self._refusals.take_last()
            if last_error and level == DiagnosticStatus.OK:
                level, message = DiagnosticStatus.WARN, last_error
            status = diag_status(self.status_name, 'lqr_controller', level, message, values)
        arr.status.append(status)
        arr.status.append(self._rate_status())
        self.pub_diag.publish(arr)

    def _rate_status(self) -> DiagnosticStatus:
        """The command rate against its band while active; inactive, no command is due."""
        name, now = f'{self.get_name()}: command rate', self.get_clock().now().nanoseconds
        assert self._rate is not None
        if self.pub_cmd is None or not self.pub_cmd.is_activated:
            self._rate.clear(now)          # the window starts again at activation
            return diag_status(name, 'actuator/speed_cmd', DiagnosticStatus.OK,
                               f'{self.lifecycle_state}: no commands due', {})
        return rate_status(name, 'actuator/speed_cmd', self._rate.check(now))


def _regate(old: StampGate, future_tolerance_s: float, max_age_s: float | None) -> StampGate:
    """A gate on new settings that keeps ``old``'s counts."""
    gate = StampGate(future_tolerance_s, max_age_s=max_age_s)
    gate.counts, gate.accepted = old.counts, old.accepted
    return gate


def main(args: list[str] | None = None) -> None:
    """Run ``lqr_controller`` until Ctrl-C or shutdown."""
    run_node('lqr_controller', LqrControllerNode, args)
