"""``pressure_sensors``: the HIS circuit pressure transducers P1 and P2 on a Linux IIO ADC.

Reads both channels at ``sample_rate_hz`` (a timer on the node clock, so ``use_sim_time``
works), calibrates them (``p = pa_per_v (v - offset_v)``), checks every reading
(:class:`his_control.core.sample_checks.SampleChecker`: unreadable, NaN, below or above the
transducer's range, spike, stuck, dropout, recovery after ``recovery_samples`` sane readings)
and publishes ``his/pressure/p1`` and ``his/pressure/p2`` (sensor_msgs/FluidPressure, Pa,
frames ``his_circuit_p1`` / ``his_circuit_p2``, variance ``noise_std_pa``^2, stamped at the
grid instant of the read, as the LVDT drivers are: :class:`GridSampler`), as ``sim_rig``
publishes them on the simulated rig without devices. A faulted channel publishes nothing.
``/diagnostics`` (``pressure_sensors: p1``, ``pressure_sensors: p2``) once a second on the
steady clock and at once when a channel's state changes.

A channel that cannot be opened (no folder, no channel file yet) is opened again at each
sample and reported ``unreadable`` meanwhile: the node never exits for a missing device.
"""
from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import FluidPressure

from his_control.core.errors import ConfigError, SampleError
from his_control.core.params import to_flat
from his_control.core.pressure import (CIRCUITS, FRAMES, PressureSensorsParams, fault_text,
                                       pressure_checker, reconfigure)
from his_control.core.sample_checks import RateMeter, SampleChecker, sensor_values, \
    summary_level
from his_control.core.units import NS
from his_control.io.iio import IioReader
from his_control.ros.grid_sampler import GridSampler
from his_control.ros.msgs import STATE_QOS, STREAM_QOS, diag_status, ns_to_stamp
from his_control.ros.params import ParamBinding
from his_control.ros.runner import run_node

_START_ONLY = ('sample_rate_hz', 'iio.', 'p1.channel', 'p2.channel')
_LEVELS = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
           'ERROR': DiagnosticStatus.ERROR}
STATUS_NAMES = {name: f'pressure_sensors: {name}' for name in CIRCUITS}


class PressureChannel:
    """One transducer: its reader (opened on demand), checker, publisher and rate."""

    def __init__(self, node: PressureSensorsNode, name: str, start_ns: int) -> None:
        p = node.binding.value
        self.name = name
        self.frame_id = FRAMES[name]
        self.channel = p.channel(name).channel
        self.checker: SampleChecker = pressure_checker(p, name, start_ns)
        self.rate = RateMeter(1.0)
        self.reader: IioReader | None = None
        self.read_errors = 0
        self.opens = 0
        self.reported = ''
        self.pub = node.create_publisher(FluidPressure, f'his/pressure/{name}', STREAM_QOS)

    def read(self, device_dir: str) -> float:
        """One reading (V); SampleError with the reason when there is none."""
        if self.reader is None:
            try:
                self.reader = IioReader(device_dir, self.channel)
                self.opens += 1
            except ConfigError as exc:
                self.read_errors += 1
                raise SampleError(str(exc)) from None
        try:
            return self.reader.read_volts()
        except SampleError:
            self.read_errors += 1
            raise

    @property
    def source(self) -> str:
        return self.reader.source if self.reader is not None else f'channel {self.channel}'


class PressureSensorsNode(Node):
    """Reads, checks and publishes the two circuit pressures."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('pressure_sensors', **kwargs)
        self.binding = ParamBinding(self, PressureSensorsParams, on_change=self._check_change)
        p = self.binding.value
        now = self._now_ns()
        self.channels = {name: PressureChannel(self, name, now) for name in CIRCUITS}
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', STATE_QOS)
        self.sampler = GridSampler(self, int(round(NS / p.sample_rate_hz)), self._on_sample)
        # A few polls per timeout: a dropout is seen at most a quarter timeout late.
        self.create_timer(min(0.05, max(0.005, p.dropout_timeout_s / 4.0)), self._on_poll)
        # On the steady clock: /diagnostics never goes silent, in sim time before any /clock.
        self.create_timer(1.0, self._publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'P1, P2 from {p.iio.device_dir} channels {p.p1.channel}, {p.p2.channel} at '
            f'{p.sample_rate_hz:g} Hz -> {self.resolve_topic_name("his/pressure/p1")}, '
            f'{self.resolve_topic_name("his/pressure/p2")}')

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    # --- parameters -----------------------------------------------------------------------
    def _check_change(self, old: PressureSensorsParams, new: PressureSensorsParams) -> None:
        before, after = to_flat(old), to_flat(new)
        frozen = [k for k in after if after[k] != before[k] and k.startswith(_START_ONLY)]
        if frozen:
            raise ConfigError(f'{", ".join(frozen)} take effect only at start: restart '
                              f'{self.get_name()}')
        for name, ch in self.channels.items():
            reconfigure(ch.checker, new, name)
        self._after_reading()

    # --- sampling -------------------------------------------------------------------------
    def _on_sample(self, instant: int, now: int) -> None:
        p = self.binding.value
        for ch in self.channels.values():
            try:
                volts = ch.read(p.iio.device_dir)
            except SampleError as exc:
                ch.checker.unreadable(str(exc), now)
                self.get_logger().warning(f'{ch.name}: {exc}', throttle_duration_sec=1.0)
                continue
            ch.rate.add(now)
            verdict = ch.checker.update(volts, now)
            if verdict.value is not None:
                msg = FluidPressure(fluid_pressure=verdict.value, variance=p.variance_pa2)
                msg.header.stamp = ns_to_stamp(instant)
                msg.header.frame_id = ch.frame_id
                ch.pub.publish(msg)
        self._after_reading()

    def _on_poll(self) -> None:
        now = self._now_ns()
        for ch in self.channels.values():
            ch.checker.poll(now)
        self._after_reading()

    def _after_reading(self) -> None:
        """Report a change of a channel's state at once, not only at the next 1 Hz tick."""
        changed = False
        for ch in self.channels.values():
            state = ch.checker.state
            if state == ch.reported:
                continue
            changed = True
            ch.reported = state
            if ch.checker.fault is not None:
                self.get_logger().warning(f'{ch.name}: {state}', throttle_duration_sec=1.0)
            elif state == 'ok':
                self.get_logger().info(f'{ch.name}: publishing', throttle_duration_sec=1.0)
        if changed:
            self._publish_diagnostics()

    # --- diagnostics ----------------------------------------------------------------------
    def statuses(self) -> list[DiagnosticStatus]:
        """One status per transducer: ERROR naming the fault while it stops publishing."""
        p = self.binding.value
        out = []
        for ch in self.channels.values():
            chk = ch.checker
            problem = chk.last_problem
            level, message = summary_level(chk, lambda fault: fault_text(fault, p, problem))
            values = sensor_values(chk, ch.rate.rate_hz(self._now_ns()), 'pa')
            values.update({'channel': ch.channel, 'iio_read_errors': ch.read_errors,
                           'late_reads': self.sampler.late_reads, 'frame_id': ch.frame_id})
            out.append(diag_status(STATUS_NAMES[ch.name], ch.source, _LEVELS[level], message,
                                   values))
        return out

    def _publish_diagnostics(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = ns_to_stamp(self._now_ns())
        arr.status.extend(self.statuses())
        self.pub_diag.publish(arr)


def main(args: list[str] | None = None) -> None:
    """Run ``pressure_sensors`` until Ctrl-C or shutdown."""
    run_node('pressure_sensors', PressureSensorsNode, args)
