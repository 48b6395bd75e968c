"""``lvdt_driver``: one LVDT (left or right) -> calibrated, checked vertical displacement.

Run once per sensor: ``lvdt_driver --ros-args -r __node:=lvdt_left -p side:=left
--params-file config/lvdt_driver.yaml``. Readings come from a backend:

- ``topic``: subscribes ``lvdt/<side>/raw`` (geometry_msgs/Vector3Stamped, ``vector.x`` in V,
  sample time = header stamp; an unstamped message gets its receipt time);
- ``iio``: polls a Linux IIO ADC channel on the node clock's grid of ``sample_rate_hz``
  periods, each reading stamped with its grid instant;
- ``serial``: reads text lines from a DAQ (non-blocking, in a timer), stamped at receipt.

Publishes ``lvdt/<side>/displacement`` (geometry_msgs/PointStamped, ``point.z`` in m, frame
``lvdt_<side>``, stamped with the sample time; never a NaN or faulted value) and
``/diagnostics`` at 1 Hz and at once when the fault state changes. The checks are
:class:`his_control.core.lvdt.checks.LvdtChecker`; the readers are in :mod:`his_control.io`.

Service ``~/zero`` (std_srvs/Trigger): makes the current position read 0 by changing the
calibration parameter (``calibration.offset_v``, or the constant term of
``calibration.polynomial_v_to_m``) through the node's own parameters, so ``ros2 param get``
shows it and the change is validated like any other. It uses the last ``zero_samples``
published readings, all since the last fault or parameter change, and answers at once:
refused with the reason while in a fault or starting, when fewer have come (with how long
to wait), when they spread more than ``zero_max_spread_m``, or when the new calibration is
refused. Why the last readings and not the next: an rclpy service answers from its callback,
so waiting for readings to come would block the single-threaded and the events executor
(the driver's default, which cannot run coroutine service callbacks) and deadlock the topic
backend; the readings are already there, and the spread check says they were taken at rest.
"""
from __future__ import annotations

from functools import partial
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from his_control.core.units import NS
from his_control.core.errors import ConfigError, MessageError, SampleError
from his_control.core.lvdt.checks import LvdtChecker
from his_control.core.lvdt.diagnostics import RateMeter, diagnostic_summary
from his_control.core.lvdt.params import LvdtDriverParams, resolve_side
from his_control.core.lvdt.zeroing import ZeroWindow, zero_changes
from his_control.core.params import to_flat
from his_control.core.rate import FrequencyStatus
from his_control.core.stamp_gate import StampGate
from his_control.io.iio import IioReader
from his_control.io.serial_daq import SerialPortReader
from his_control.ros.grid_sampler import GridSampler
from his_control.ros.msgs import (SENSOR_QOS, STATE_QOS, RefusalLog, check_finite, check_frame,
                                  diag_status, ns_to_stamp, rate_status, stamp_to_ns)
from his_control.ros.params import ParamBinding
from his_control.ros.runner import run_node

#: Parameters that take effect only at start (they choose topics, devices, timers).
_START_ONLY = ('side', 'backend', 'sample_rate_hz', 'iio.', 'serial.')
_LEVELS = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
           'ERROR': DiagnosticStatus.ERROR}


class LvdtDriverNode(Node):
    """Reads one LVDT through a backend, checks and publishes its displacement."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('lvdt_driver', **kwargs)
        self.binding = ParamBinding(self, LvdtDriverParams, on_change=self._check_change)
        p = self.binding.value
        self.side = resolve_side(p.side, self.get_name())
        self.frame_id = f'lvdt_{self.side}'
        self.checker = LvdtChecker(p, self._now_ns())
        self.rate = RateMeter(1.0)
        self.rate_status = FrequencyStatus(p.rate_check)
        self.iio: IioReader | None = None
        self.serial: SerialPortReader | None = None
        self.sampler: GridSampler | None = None
        self._unstamped = 0
        self._reported_state = ''
        # A raw sample stamped ahead of the node clock is refused before the checks: taken,
        # it would be published and make every real sample after it go 'backwards'.
        self._gate = StampGate(p.future_stamp_tolerance_s)
        self._refusals = RefusalLog(self.get_logger())
        self._zero = ZeroWindow(p.zero_samples)

        self.pub = self.create_publisher(PointStamped, f'lvdt/{self.side}/displacement',
                                         SENSOR_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', STATE_QOS)
        if p.backend == 'topic':
            self.source = self.resolve_topic_name(f'lvdt/{self.side}/raw')
            self.create_subscription(Vector3Stamped, f'lvdt/{self.side}/raw', self._on_raw,
                                     SENSOR_QOS)
        elif p.backend == 'iio':
            self.iio = IioReader(p.iio.device_dir, p.iio.channel)
            self.source = f'iio {self.iio.source}'
            # Sampled on the clock's grid, stamped with the grid instant (GridSampler): the
            # two LVDT drivers stamp the same instants and the estimator pairs them.
            iio = self.iio
            self.sampler = GridSampler(
                self, int(round(NS / p.sample_rate_hz)),
                lambda instant, now: self._on_iio(iio, instant, now))
        else:
            self.serial = SerialPortReader(p.serial.port, p.serial.baud_rate,
                                           p.serial.line_format,
                                           int(NS / p.sample_rate_hz))
            self.source = f'serial {p.serial.port} ({p.serial.line_format})'
            self.create_timer(0.5 / p.sample_rate_hz, partial(self._on_serial, self.serial))
        self.create_service(Trigger, '~/zero', self._on_zero)
        # A few polls per timeout: a dropout is seen at most a quarter timeout late.
        self.create_timer(min(0.05, max(0.005, p.dropout_timeout_s / 4.0)), self._on_poll)
        # On the steady clock: /diagnostics never goes silent, in sim time before any /clock.
        self.create_timer(1.0, partial(self._publish_diagnostics, True),
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f'{self.side} LVDT from {self.source} -> '
                               f'{self.resolve_topic_name(f"lvdt/{self.side}/displacement")}')

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    # --- parameters -----------------------------------------------------------------------
    def _check_change(self, old: LvdtDriverParams, new: LvdtDriverParams) -> None:
        before, after = to_flat(old), to_flat(new)
        frozen = [k for k in after if after[k] != before[k] and k.startswith(_START_ONLY)]
        if frozen:
            raise ConfigError(f'{", ".join(frozen)} take effect only at start: restart '
                              f'{self.get_name()}')
        self.checker.reconfigure(new)
        self._zero.clear(new.zero_samples)
        self.rate_status.set_params(new.rate_check)
        self._after_reading()

    # --- backends -------------------------------------------------------------------------
    def _on_raw(self, msg: Vector3Stamped) -> None:
        rx = self._now_ns()
        stamp = stamp_to_ns(msg.header.stamp)
        try:
            # A NaN or infinite voltage is the checker's business (a fault it reports);
            # NaN elsewhere in the vector or another frame is a malformed message.
            volts = float(msg.vector.x)
            check_finite((msg.vector.y, msg.vector.z), 'vector')
            check_frame(msg.header, self.frame_id)
            if stamp == 0:
                self._unstamped += 1
                stamp = rx
            self._gate.check(stamp, rx)
        except (MessageError, SampleError) as exc:
            self._refusals.note('raw sample', exc)
            return
        self._take(volts, stamp, rx)

    def _on_iio(self, reader: IioReader, instant: int, now: int) -> None:
        try:
            volts = reader.read_volts()
        except SampleError as exc:
            # No reading: if it persists the dropout check reports it.
            self.get_logger().warning(str(exc), throttle_duration_sec=1.0)
            return
        self._take(volts, instant, now)

    def _on_serial(self, reader: SerialPortReader) -> None:
        now = self._now_ns()
        errors = reader.port_errors
        for stamp, line in reader.read(now):
            self._take(line.volts, stamp, now)
        if reader.port_errors != errors:
            self.get_logger().error(reader.last_error, throttle_duration_sec=1.0)

    # --- checks and outputs ---------------------------------------------------------------
    def _take(self, volts: float, stamp_ns: int, rx_ns: int) -> None:
        self.rate.add(rx_ns)
        verdict = self.checker.update(volts, stamp_ns, rx_ns)
        if verdict.z_m is None:
            self._zero.clear()
        else:
            self._zero.add(verdict.z_m)
            msg = PointStamped()
            msg.header.stamp = ns_to_stamp(stamp_ns)
            msg.header.frame_id = self.frame_id
            msg.point.z = verdict.z_m
            self.pub.publish(msg)
            self.rate_status.tick()
        self._after_reading()

    def _on_poll(self) -> None:
        self.checker.poll(self._now_ns())
        if self.checker.fault is not None:
            self._zero.clear()
        self._after_reading()

    # --- zero -----------------------------------------------------------------------------
    def _on_zero(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Make the current position read 0, or refuse with the reason (module doc)."""
        response.success, response.message = self._zero_now()
        # rclpy refuses one call site logging at two severities: two calls.
        if response.success:
            self.get_logger().info(f'zero: {response.message}')
        else:
            self.get_logger().warning(f'zero: {response.message}')
        return response

    def _zero_now(self) -> tuple[bool, str]:
        p = self.binding.value
        state = self.checker.state
        if self.checker.fault is not None:
            return False, f'refused: the {self.side} LVDT is in fault ({state})'
        if state != 'ok':
            return False, f'refused: the {self.side} LVDT is not publishing yet ({state})'
        try:
            mean, spread = self._zero.steady_mean(p.zero_max_spread_m, p.sample_rate_hz)
        except SampleError as exc:
            return False, f'refused: {exc}'
        n = len(self._zero)
        changes = zero_changes(p.calibration, mean)
        result = self.set_parameters([Parameter(k, value=v) for k, v in changes.items()])[0]
        if not result.successful:
            return False, f'refused: the zeroed calibration is not accepted: {result.reason}'
        shown = ', '.join(f'{k} {to_flat(p)[k]!r} -> {v!r}' for k, v in changes.items())
        return True, (f'zeroed: {shown} (the mean of the last {n} readings'
                      f', {mean * 1e3:.4f} mm, spread {spread * 1e3:.3g} mm, now '
                      'reads 0)')

    def _after_reading(self) -> None:
        """Report a change of fault state at once, not only at the next 1 Hz tick."""
        state = self.checker.state
        if state == self._reported_state:
            return
        self._reported_state = state
        if self.checker.fault is not None:
            self.get_logger().warning(f'{self.side} LVDT: {state}', throttle_duration_sec=1.0)
        elif state == 'ok':
            self.get_logger().info(f'{self.side} LVDT: publishing', throttle_duration_sec=1.0)
        self._publish_diagnostics()

    def _publish_diagnostics(self, periodic: bool = False) -> None:
        """The driver's status; with ``periodic`` (the 1 Hz timer) its sample rate's too."""
        now = self._now_ns()
        level, message, values = diagnostic_summary(self.checker, self.rate.rate_hz(now))
        values['backend'] = self.binding.value.backend
        if self.binding.value.backend == 'topic':
            values['unstamped_samples'] = self._unstamped
            values['future_samples_refused'] = self._gate.counts['future']
            values['malformed_messages'] = self._refusals.malformed
        if self.iio is not None:
            values['iio_read_errors'] = self.iio.read_errors
            values['iio_late_reads'] = self.sampler.late_reads if self.sampler else 0
        if self.serial is not None:
            values['serial_lines'] = self.serial.parser.lines
            values['serial_garbage_lines'] = self.serial.parser.garbage
            values['serial_port_errors'] = self.serial.port_errors
            values['serial_port_open'] = self.serial.is_open
        arr = DiagnosticArray()
        arr.header.stamp = ns_to_stamp(now)
        arr.status.append(diag_status(f'{self.get_name()}: sensor', self.source, _LEVELS[level],
                                      message, values))
        if periodic:
            arr.status.append(rate_status(f'{self.get_name()}: sample rate',
                                          f'lvdt/{self.side}/displacement',
                                          self.rate_status.check(now)))
        self.pub_diag.publish(arr)

    def destroy_node(self) -> None:
        """Close the serial port with the node."""
        if self.serial is not None:
            self.serial.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run ``lvdt_driver`` until Ctrl-C or shutdown."""
    run_node('lvdt_driver', LvdtDriverNode, args)
