"""``roll_estimator``: roll measurement and Kalman estimate from the two LVDT displacements.

Subscribes ``lvdt/left/displacement`` and ``lvdt/right/displacement`` (PointStamped, point.z,
m, sensor QoS), ``actuator/state`` (JointState, his_piston position m and velocity m/s) and
``actuator/speed_cmd`` (JointState, his_motor velocity rad/s). Publishes, stamped with the
measurement time (reliable QoS, which any subscriber matches):

* ``roll/measured`` (Vector3Stamped, vector.x = roll rad, frame base_link), one per pair;
* ``roll/estimate`` (JointState): 'roll' (position rad, velocity rad/s, effort = estimated
  disturbance N·m), 'estimate_valid' (position 1.0 / 0.0), then 'x1'..'xn' and 'd' with
  position = state (SI) and effort = its 1 sigma;
* ``roll/estimate/covariance`` (Float64MultiArray, row-major, dims 'rows', 'cols');
* ``/diagnostics`` at 1 Hz.

While measurements are missing it publishes predictions at ``predict_rate_hz``. The filter is
:class:`his_control.core.estimation.RollEstimator`.
"""
from __future__ import annotations

from array import array
from functools import partial
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from his_control.core.units import NS
from his_control.core.errors import MessageError, SampleError
from his_control.core.estimation import RollEstimate, RollEstimator, RollEstimatorParams
from his_control.core.model_io import load_model
from his_control.core.rate import FrequencyStatus
from his_control.core.stamp_gate import StampGate
from his_control.resources import config_path
from his_control.ros.intake import PolledInputs
from his_control.ros.msgs import (SENSOR_QOS, STATE_QOS, STREAM_QOS, RefusalLog, diag_status,
                                  joint_value, joint_velocity, ns_to_stamp, point_z,
                                  rate_status, stamp_to_ns)
from his_control.ros.params import ParamBinding
from his_control.ros.runner import run_node

FRAME = 'base_link'


class RollEstimatorNode(Node):
    """Converts LVDT and actuator messages for the core estimator and publishes its output."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('roll_estimator', **kwargs)
        #: its status on /diagnostics, '<node>: <task>' as diagnostic_updater names them
        self.status_name = f'{self.get_name()}: estimate'
        self.binding = ParamBinding(self, RollEstimatorParams, on_change=self._check_change,
                                    rig_node='roll_estimator')
        p = self.binding.value
        model_path = config_path(p.model_file)
        self.core = RollEstimator(p, load_model(model_path).si())
        self._names = ['roll', 'estimate_valid', *self.core.filter.state_names]
        n = len(self.core.filter.state_names)
        self._cov_dims = [MultiArrayDimension(label='rows', size=n, stride=n * n),
                          MultiArrayDimension(label='cols', size=n, stride=n)]
        self.get_logger().info(
            f'plant {model_path}: states {", ".join(self.core.filter.state_names)}; '
            f'measurement noise {p.measurement_noise_rad:.3g} rad')

        self.pub_measured = self.create_publisher(Vector3Stamped, 'roll/measured', STREAM_QOS)
        self.pub_estimate = self.create_publisher(JointState, 'roll/estimate', STREAM_QOS)
        self.pub_cov = self.create_publisher(Float64MultiArray, 'roll/estimate/covariance',
                                             STREAM_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', STATE_QOS)
        for side in ('left', 'right'):
            self.create_subscription(
                PointStamped, f'lvdt/{side}/displacement',
                partial(self._on_displacement, side), SENSOR_QOS)
        self.create_subscription(JointState, 'actuator/state', self._on_actuator, STATE_QOS)
        # The motor command, the prediction's input: only the newest counts. Taken before each
        # measurement and each prediction uses it, so a flood on the command topic (which the
        # rig reads too) costs a bounded intake instead of the node's whole time.
        self._inputs = PolledInputs(self)
        self._inputs.add(JointState, 'actuator/speed_cmd', STATE_QOS, self._on_command)

        self._last_stamp_ns: int | None = None     # newest estimate's stamp (measurement time)
        self._last_receipt_ns: int | None = None   # node clock when its measurement came in
        # No input may be stamped ahead of the node clock: a sample from the future would
        # pass for the newest and turn every real one after it into a time jump (a reset).
        self._gate = StampGate(p.future_stamp_tolerance_s)
        self._refusals = RefusalLog(self.get_logger())
        self._diag_prev = (self.get_clock().now().nanoseconds, 0, 0.0, 0)
        self._rate = FrequencyStatus(p.rate_check)
        self.create_timer(1.0 / p.predict_rate_hz, self._on_tick)
        # On the steady clock: /diagnostics never goes silent, in sim time before any /clock
        # or when it stalls (the figures are still per second of the node clock).
        self.create_timer(1.0, self._on_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

    # --- parameters -----------------------------------------------------------------------
    def _check_change(self, _old: RollEstimatorParams, new: RollEstimatorParams) -> None:
        self.core.set_params(new)
        self._rate.set_params(new.rate_check)

    # --- inputs ---------------------------------------------------------------------------
    def destroy_node(self) -> None:
        """Release the polled inputs, then the node."""
        self._inputs.destroy()
        super().destroy_node()

    def _on_displacement(self, side: str, msg: PointStamped) -> None:
        self._inputs.drain()
        try:
            z = point_z(msg, f'lvdt_{side}')
            stamp = stamp_to_ns(msg.header.stamp)
            self._gate.check(stamp, self.get_clock().now().nanoseconds)
            estimates = self.core.offer_displacement(side, stamp, z)
        except (MessageError, SampleError) as exc:
            self._refusals.note(f'{side} displacement', exc)
            return
        for est in estimates:
            self._last_stamp_ns = est.t_ns
            self._last_receipt_ns = self.get_clock().now().nanoseconds
            self._publish(est)

    def _on_actuator(self, msg: JointState) -> None:
        try:
            position = joint_value(msg, 'his_piston', 'position')
            # JointState may leave velocity empty: then the piston speed is not known.
            velocity = joint_value(msg, 'his_piston', 'velocity') if msg.velocity else None
            stamp = stamp_to_ns(msg.header.stamp)
            self._gate.check(stamp, self.get_clock().now().nanoseconds)
            self.core.offer_actuator_state(stamp, position, velocity)
        except (MessageError, SampleError) as exc:
            self._refusals.note('actuator state', exc)

    def _on_command(self, msg: JointState) -> None:
        try:
            speed = joint_velocity(msg, 'his_motor')
            self._gate.check(stamp_to_ns(msg.header.stamp), self.get_clock().now().nanoseconds)
            self.core.offer_motor_command(speed)
        except (MessageError, SampleError) as exc:
            self._refusals.note('speed command', exc)

    # --- outputs --------------------------------------------------------------------------
    def _stamp_time_now(self) -> int | None:
        """Now on the measurements' time base: the last stamp plus the time since it came."""
        if self._last_stamp_ns is None or self._last_receipt_ns is None:
            return None
        return self._last_stamp_ns + self.get_clock().now().nanoseconds - self._last_receipt_ns

    def _on_tick(self) -> None:
        self._inputs.drain()
        t_ns = self._stamp_time_now()
        if t_ns is None:
            return
        est = self.core.tick(t_ns)
        if est is not None:
            self._publish(est)

    def _publish(self, est: RollEstimate) -> None:
        # The estimate first: the controller waits for it; the rest is for monitoring.
        stamp = ns_to_stamp(est.t_ns)
        n = len(est.x)
        js = JointState()
        js.header.stamp = stamp
        js.header.frame_id = FRAME
        js.name = self._names
        js.position = array('d', (est.roll_rad, 1.0 if est.valid else 0.0, *est.x))
        js.velocity = array('d', (est.roll_rate_rad_s, *([0.0] * (n + 1))))
        js.effort = array('d', (est.disturbance_nm, 0.0, *est.sigma))
        self.pub_estimate.publish(js)
        self._rate.tick()
        if est.measured_roll_rad is not None:
            msg = Vector3Stamped()
            msg.header.stamp = stamp
            msg.header.frame_id = FRAME
            msg.vector.x = est.measured_roll_rad
            self.pub_measured.publish(msg)
        cov = Float64MultiArray()
        cov.layout.dim = self._cov_dims
        cov.data = array('d', est.P.ravel())
        self.pub_cov.publish(cov)

    def _on_diagnostics(self) -> None:
        now = self.get_clock().now().nanoseconds
        stats = self.core.filter.stats
        t_prev, updates_prev, nis_sum_prev, nis_n_prev = self._diag_prev
        self._diag_prev = (now, stats.updates, stats.nis_sum, stats.nis_count)
        period_s = (now - t_prev) / NS
        nis_n = stats.nis_count - nis_n_prev
        t_est = self._stamp_time_now()
        status = 'waiting' if t_est is None else self.core.status(t_est)
        level, message = {
            'waiting': (DiagnosticStatus.WARN, 'no measurements yet'),
            'tracking': (DiagnosticStatus.OK, 'tracking'),
            'predicting': (DiagnosticStatus.WARN, 'no measurements: predicting only'),
            'invalid': (DiagnosticStatus.ERROR, 'estimate invalid'),
        }[status]
        last_error = self._refusals.take_last()
        if last_error and level == DiagnosticStatus.OK:
            level, message = DiagnosticStatus.WARN, last_error
        since = 'n/a' if self._last_receipt_ns is None else \
            f'{(now - self._last_receipt_ns) / NS:.3f}'
        pairer = self.core.pairer
        arr = DiagnosticArray()
        arr.header.stamp = ns_to_stamp(now)
        arr.status.append(diag_status(self.status_name, 'roll_estimator', level, message, {
            'status': status,
            'update_rate_hz': f'{(stats.updates - updates_prev) / period_s:.1f}'
                              if period_s > 0 else 'n/a',
            'samples_paired': pairer.paired,
            'unmatched_dropped': pairer.unmatched,
            'samples_refused': self.core.samples_refused,
            'outliers_rejected': stats.outliers,
            'jumps_detected': stats.jumps,
            'resets': stats.total_resets,
            **{f'resets_{k}': v for k, v in stats.resets.items()},
            'mean_nis': f'{(stats.nis_sum - nis_sum_prev) / nis_n:.3f}' if nis_n else 'n/a',
            'time_since_measurement_s': since,
            'actuator_samples_refused': self.core.filter.piston.refused,
            'malformed_messages': self._refusals.malformed,
            **{f'stamps_refused_{k}': v for k, v in self._gate.counts.items()
               if k in ('unstamped', 'future')},
        }))
        arr.status.append(rate_status(f'{self.get_name()}: update rate', 'roll/estimate',
                                      self._rate.check(now)))
        self.pub_diag.publish(arr)


def main(args: list[str] | None = None) -> None:
    """Run ``roll_estimator`` until Ctrl-C or shutdown."""
    run_node('roll_estimator', RollEstimatorNode, args)
