"""``sim_rig``: the simulated HIS half-car rig, standing in for the hardware.

Subscribes ``actuator/speed_cmd`` (JointState, his_motor velocity, rad/s) and
``disturbance/roll_moment`` (WrenchStamped, torque.x, N·m). Publishes the raw LVDT voltages,
the actuator state, circuit pressures, ground truth under ``sim/``, ``/diagnostics`` and, when
``publish_clock`` is set, ``/clock`` from its own sim time. Services ``~/drop_test``,
``~/reset`` and ``~/let_go`` (the crane lets go of a frame held for a release drop before its
``drop.hold_s`` is up: a simulated operator's hand) (std_srvs/Trigger). The physics is
:class:`his_control.sim.rig.RigSimulator`.

With ``devices.enabled`` the rig simulates its devices instead of those topics
(:mod:`his_control.sim.rig_devices`): a CiA 402 drive on a CAN bus on 127.0.0.1 for
``motor_drive``, an IIO folder for the LVDT drivers (iio backend), the pressures, the load cell
and the roll actuator's DAC. It then publishes only ``sim/truth``, ``/clock`` and
``/diagnostics``; in lock step it waits for the drive's next command frame.
"""
from __future__ import annotations

import math
import sys
import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import FluidPressure, JointState
from std_srvs.srv import Trigger

from his_control.core.units import NS
from his_control.core.errors import ConfigError, HisControlError, MessageError, SampleError
from his_control.core.model_io import load_model
from his_control.core.params import to_flat
from his_control.resources import config_path
from his_control.ros.intake import PolledInputs
from his_control.ros.msgs import (CLOCK_QOS, SENSOR_QOS, STATE_QOS, STREAM_QOS, RefusalLog,
                                  diag_status, joint_state, joint_velocity, ns_to_stamp,
                                  stamp_to_ns, torque_x)
from his_control.ros.params import ParamBinding
from his_control.ros.runner import run_node
from his_control.sim.rig import RigOutputs, RigSimulator, SimRigParams
from his_control.sim.rig_devices import RigDevices

#: Parameters that may change while running; the rest need a restart.
_LIVE_PREFIXES = ('fault_left.', 'fault_right.', 'drop.', 'device_faults.')
#: At most this many samples are published to catch up in one timer tick (wall mode).
_MAX_CATCH_UP = 10
#: The interpreter's thread switch interval the rig asks for (see the physics thread).
_SWITCH_INTERVAL_S = 0.0005
#: Lock step: how often the physics thread looks for the command it waits for (s).
_LOCKSTEP_POLL_S = 0.0005


class SimRigNode(Node):
    """Steps the rig on a timer and converts between messages and the core simulator."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('sim_rig', **kwargs)
        self.binding = ParamBinding(self, SimRigParams, on_change=self._check_change,
                                    rig_node='sim_rig')
        p = self.binding.value
        if p.publish_clock and self.get_parameter('use_sim_time').value:
            raise ConfigError('publish_clock: the rig is the clock source; do not set '
                              'use_sim_time on sim_rig')
        model_path = config_path(p.model_file)
        start_ns = NS if p.publish_clock else self.get_clock().now().nanoseconds
        # plant half_car: the physical model of half_car.*, the model file is not read.
        file_plant = load_model(model_path).si() if p.plant == 'transfer_function' else None
        self.rig = RigSimulator(p, file_plant, start_ns)
        self.get_logger().info(
            f'plant {model_path if file_plant is not None else "half_car"}: poles '
            f'{", ".join(f"{z:.3f}" for z in self.rig.plant_si.poles())} rad/s; '
            f'drop moment {self.rig.drop_moment_nm:.2f} N*m; '
            f'{"sim time x" + str(p.real_time_factor) if p.publish_clock else "real time"}')

        # Devices: the simulated drive on CAN and the IIO folder stand beneath the hardware
        # drivers, which publish the sensor and actuator topics; the rig takes no command
        # topic. Otherwise the rig is those topics.
        self.devices = RigDevices(p.devices) if p.devices.enabled else None
        self._rpdos_at_step = 0
        if self.devices is None:
            self.pub_left = self.create_publisher(Vector3Stamped, 'lvdt/left/raw', SENSOR_QOS)
            self.pub_right = self.create_publisher(Vector3Stamped, 'lvdt/right/raw',
                                                   SENSOR_QOS)
            self.pub_actuator = self.create_publisher(JointState, 'actuator/state',
                                                      STREAM_QOS)
            self.pub_p1 = self.create_publisher(FluidPressure, 'his/pressure/p1', STREAM_QOS)
            self.pub_p2 = self.create_publisher(FluidPressure, 'his/pressure/p2', STREAM_QOS)
        else:
            self.get_logger().info(
                f'devices: CiA 402 drive node {p.devices.node_id} on CAN hub '
                f'{p.devices.can_host}:{self.devices.port}, IIO folder '
                f'{p.devices.device_dir}')
        self.pub_truth = self.create_publisher(JointState, 'sim/truth', STREAM_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', STATE_QOS)
        self.pub_clock = (self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
                          if p.publish_clock else None)
        # Taken by the physics thread before each step, at most a queue's depth each: only the
        # newest command is in force, and a flood on either topic costs a bounded intake.
        self._inputs = PolledInputs(self)
        self._pace_ns: int | None = None
        self._load_cell_ns: int | None = None
        if self.devices is None:
            self._inputs.add(JointState, 'actuator/speed_cmd', STATE_QOS, self._on_command)
            self._inputs.add(WrenchStamped, 'disturbance/roll_moment', STATE_QOS,
                             self._on_disturbance)
        elif p.lockstep:
            # Lock step on devices: the rig paces itself on the controller's commands (their
            # stamps only; what moves the motor is the drive's target).
            self._inputs.add(JointState, 'actuator/speed_cmd', STATE_QOS, self._on_pace)
            # And, while roll_actuator reads the load cell (FVI on the hardware path), on
            # its readings: a reader the rig did not wait for would read late, skip samples
            # or stamp one sample's moment with another's instant on a loaded machine.
            self._inputs.add(JointState, 'disturbance/measured', STREAM_QOS,
                             self._on_load_cell)
        self.create_service(Trigger, '~/drop_test', self._on_drop_test)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.create_service(Trigger, '~/let_go', self._on_let_go)

        self._publish_ns = p.steps_per_publish * self.rig.dt_ns
        self._overruns = 0
        self._published = 0
        self._lockstep_misses = 0
        self._fault_since = {'left': 0, 'right': 0}   # rig ns the fault mode last changed
        self._refusals = RefusalLog(self.get_logger())
        self._waiting_since = 0
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        if not p.publish_clock:
            # Real time: the rig's time line starts now, after the set-up (sizing the drop
            # moment takes a while), so sample stamps agree with every other node's clock.
            self.rig.t_ns = self.get_clock().now().nanoseconds
        self._wall_start = self._wall.now().nanoseconds
        self._sim_start = self.rig.t_ns
        if p.publish_clock:
            per_tick = max(1, math.ceil(p.publish_rate_hz * p.real_time_factor / 1000.0))
            self._per_tick = per_tick
            period = per_tick / (p.publish_rate_hz * p.real_time_factor)
        else:
            self._per_tick = 1
            period = 1.0 / p.publish_rate_hz
        # The physics runs on its own thread, not on an executor timer: a flood of input
        # messages (even ones refused at once) must not starve the rig's sample rate
        # (issue 13: 20 k NaN commands/s cut it to 0-123 samples/s on the events executor).
        # The lock keeps a step and the callbacks that touch the rig apart.
        # A waiting thread gets the GIL after the switch interval (5 ms by default, a whole
        # sample period): ask for it sooner, so the physics thread's tick is not held up by a
        # callback thread busy with a flood.
        sys.setswitchinterval(min(sys.getswitchinterval(), _SWITCH_INTERVAL_S))
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._physics = threading.Thread(target=self._run_physics, args=(period,),
                                         name='sim_rig physics', daemon=True)
        # It starts with the spinning (a one-shot timer), as a timer would: in a composed
        # process the other nodes are still being built meanwhile and hear nothing.
        self._starter = self.create_timer(0.0, self._start_physics, clock=self._wall)
        self.create_timer(1.0, self._on_diagnostics, clock=self._wall)

    # --- the physics thread ---------------------------------------------------------------
    def _start_physics(self) -> None:
        """The first spin: the time line starts now (real time), then the thread."""
        self._starter.cancel()
        if self._physics.is_alive() or self._stop.is_set():
            return
        with self._lock:
            if self.pub_clock is None:
                self.rig.t_ns = self.get_clock().now().nanoseconds
            self._wall_start = self._wall.now().nanoseconds
            self._sim_start = self.rig.t_ns
        self._physics.start()

    def _run_physics(self, period_s: float) -> None:
        """Tick every ``period_s`` (steady clock) until the node is destroyed."""
        next_s = time.monotonic()
        while not self._stop.is_set():
            waiting = False
            try:
                with self._lock:
                    waiting = self._on_tick()
            except Exception as exc:  # noqa: BLE001 (the thread must not die silently)
                if not self.context.ok() or self._stop.is_set():
                    return     # shutting down: a publisher's context went invalid
                self.get_logger().error(f'physics tick failed: {exc!r}',
                                        throttle_duration_sec=1.0)
            if waiting:
                # Lock step, the command not in yet: look again shortly. Not at the next
                # tick (the rig would then run at whole periods, half its pace when the
                # loop's round trip is a little longer than one), nor at once (a busy loop
                # takes the CPU the loop needs). The pace restarts from the step.
                next_s = time.monotonic()
                self._stop.wait(_LOCKSTEP_POLL_S)
                continue
            next_s += period_s
            delay = next_s - time.monotonic()
            if delay < -1.0:
                next_s = time.monotonic()     # far behind (a stopped process): start afresh
            self._stop.wait(max(0.0, delay))

    def stop(self) -> None:
        """Stop the physics thread (the runner calls this before destroying the node)."""
        self._stop.set()
        if self._physics.is_alive() and threading.current_thread() is not self._physics:
            self._physics.join(timeout=2.0)

    def destroy_node(self) -> None:
        """Stop the physics thread, then the node."""
        self.stop()
        self._inputs.destroy()
        if self.devices is not None:
            self.devices.close()
        super().destroy_node()

    # --- parameters -----------------------------------------------------------------------
    def _check_change(self, old: SimRigParams, new: SimRigParams) -> None:
        before, after = to_flat(old), to_flat(new)
        frozen = [k for k in after if after[k] != before[k] and not k.startswith(_LIVE_PREFIXES)]
        if frozen:
            raise ConfigError(f'{", ".join(frozen)} take effect only at start: restart sim_rig')
        if new.device_faults != old.device_faults:
            if self.devices is None:
                raise ConfigError('device_faults: the rig simulates no devices '
                                  '(devices.enabled is false)')
            self.devices.set_faults(new.device_faults)
            self.get_logger().warn(f'simulated drive fault: {new.device_faults.drive}')
        with self._lock:
            self.rig.set_faults(new.fault_left, new.fault_right)
            for side, was, now in (('left', old.fault_left, new.fault_left),
                                   ('right', old.fault_right, new.fault_right)):
                if now.mode != was.mode:
                    self._fault_since[side] = self.rig.t_ns   # the first sample it affects
            self.rig.params = new
            self.rig.drop_moment_nm = self.rig.resolve_drop_moment(new.drop)

    # --- inputs ---------------------------------------------------------------------------
    def _receipt_ns(self) -> int | None:
        """The rig's clock at receipt: its own time in sim time, else the node clock."""
        return None if self.pub_clock is not None else self.get_clock().now().nanoseconds

    def _on_command(self, msg: JointState) -> None:
        try:
            speed = joint_velocity(msg, 'his_motor')
            self.rig.offer_command(speed, stamp_to_ns(msg.header.stamp), self._receipt_ns())
        except (MessageError, SampleError) as exc:
            self._refusals.note('speed command', exc)

    def _on_pace(self, msg: JointState) -> None:
        """Devices in lock step: note the newest command stamp (never applied)."""
        stamp = stamp_to_ns(msg.header.stamp)
        if self._pace_ns is None or stamp > self._pace_ns:
            self._pace_ns = stamp

    def _on_load_cell(self, msg: JointState) -> None:
        """Devices in lock step: note the newest load cell reading's stamp (never applied)."""
        stamp = stamp_to_ns(msg.header.stamp)
        if self._load_cell_ns is None or stamp > self._load_cell_ns:
            self._load_cell_ns = stamp

    def _on_disturbance(self, msg: WrenchStamped) -> None:
        try:
            moment = torque_x(msg, 'roll_actuator')
            self.rig.offer_disturbance(moment, stamp_to_ns(msg.header.stamp),
                                       self._receipt_ns())
        except (MessageError, SampleError) as exc:
            self._refusals.note('roll moment', exc)

    def _on_drop_test(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        mode = self.binding.value.drop.mode
        try:
            with self._lock:
                value = self.rig.start_drop(mode)
        except HisControlError as exc:
            res.success, res.message = False, str(exc)
            return res
        res.success = True
        start_ns = self.rig.drop_start_ns
        assert start_ns is not None   # start_drop() set it
        t_drop = start_ns / 1e9
        res.message = (f'step drop: {value:.3f} N*m from t={t_drop:.3f} s' if mode == 'step'
                       else f'release: held at {math.degrees(value):.3f} deg, let go at '
                       f't={t_drop:.3f} s')
        self.get_logger().info(res.message)
        return res

    def _on_let_go(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        with self._lock:
            done = self.rig.let_go()
        res.success = done
        res.message = (f'let go at t={self.rig.t_ns / 1e9:.3f} s' if done else
                       'nothing is held: start a release drop first')
        return res

    def _on_reset(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        with self._lock:
            self.rig.reset()
        res.success, res.message = True, f'rig reset at t={self.rig.t_ns / 1e9:.3f} s'
        return res

    # --- stepping and outputs -------------------------------------------------------------
    def _on_tick(self) -> bool:
        """Step what is due; True when the lock step waits for a command."""
        p = self.binding.value
        steps = p.steps_per_publish
        if p.publish_clock:
            for _ in range(self._per_tick):
                self._inputs.drain()      # what came in since the last step (locked)
                if p.lockstep and not self._lockstep_ready(p):
                    return True
                self._from_devices()
                self.rig.step(steps)
                self._publish(self.rig.outputs())
                self._waiting_since = self._wall.now().nanoseconds
            return False
        self._inputs.drain()
        behind = (self._wall.now().nanoseconds - self._wall_start) - \
            (self.rig.t_ns - self._sim_start)
        due = int(behind // self._publish_ns)
        if due > _MAX_CATCH_UP:
            self._overruns += due - _MAX_CATCH_UP
            self._from_devices()
            self.rig.step(steps * (due - _MAX_CATCH_UP))
            due = _MAX_CATCH_UP
        for _ in range(due):
            self._from_devices()
            self.rig.step(steps)
            self._publish(self.rig.outputs())
        return False

    def _from_devices(self) -> None:
        """Devices: the drive's commanded speed and the roll actuator's moment, in force from
        now (the drive holds its target; ``motor_drive`` times a silent controller out)."""
        if self.devices is None:
            return
        t = self.rig.t_ns
        self._rpdos_at_step = self.devices.commands_received()
        try:
            self.rig.offer_command(self.devices.command(), t)
            self.rig.offer_disturbance(self.devices.roll_actuator_nm(), t)
        except SampleError as exc:
            self._refusals.note('device command', exc)

    def _lockstep_ready(self, p: SimRigParams) -> bool:
        """True when the command for the last sample is in (and, while a roll moment comes
        every sample, its moment too), or the wait timed out. Devices: the controller's
        command for the last sample is out and, while the drive follows commands, it has
        taken a new one since the last step (``motor_drive`` sends one per command); a
        drive stopped for a fault or disabled takes none, and the rig paces on the commands
        alone."""
        if self._published == 0:
            return True
        if self.devices is not None:
            t = self.rig.t_ns
            commanded = self._pace_ns is not None and self._pace_ns >= t
            taken = self.devices.commands_received() > self._rpdos_at_step or \
                self.devices.drive.state != 'operation_enabled'
            # A load cell stream (one reading a sample): wait for this sample's reading too;
            # a stream that stops costs one timeout, then the rig paces on the commands.
            cell = self._load_cell_ns
            read = cell is None or cell >= t or cell < t - self._publish_ns
            if commanded and taken and read:
                return True
            if self._wall.now().nanoseconds - self._waiting_since > \
                    p.lockstep_timeout_s * NS:
                self._lockstep_misses += 1
                return True
            return False
        t = self.rig.t_ns
        stamp = self.rig.command_gate.stamp_ns
        moment = self.rig.disturbance_gate.stamp_ns
        # A moment stream (the FVI sweep's excitation, one a sample): without its sample the
        # rig would hold the last moment whenever the sweep's tick is late (seen under load:
        # moments held 10-40 ms, and a short sweep's b1 17 % off). A stream that stops
        # costs one timeout, then the rig waits for the command alone.
        streaming = moment is not None and moment >= t - self._publish_ns
        if stamp is not None and stamp >= t and \
                (not streaming or (moment is not None and moment >= t)):
            return True
        if self._wall.now().nanoseconds - self._waiting_since > p.lockstep_timeout_s * NS:
            self._lockstep_misses += 1
            return True
        return False

    def _publish(self, out: RigOutputs) -> None:
        stamp = ns_to_stamp(out.t_ns)
        if self.devices is not None:
            # The devices first, then the clock: a driver polling on sim time reads this
            # sample's values once its clock says the sample's time.
            self.devices.write(out.t_ns, out.motor_angle_rad, out.motor_speed_rad_s,
                               out.lvdt_left_v, out.lvdt_right_v, out.p1_pa, out.p2_pa,
                               out.disturbance_nm)
        if self.pub_clock is not None:
            self.pub_clock.publish(ClockMsg(clock=stamp))
        if self.devices is None:
            self._publish_topics(out, stamp)
        self._publish_truth(out)

    def _publish_topics(self, out: RigOutputs, stamp: Any) -> None:
        """The sensor and actuator topics (no devices): what the drivers publish on a rig."""
        for pub, volts, frame in ((self.pub_left, out.lvdt_left_v, 'lvdt_left'),
                                  (self.pub_right, out.lvdt_right_v, 'lvdt_right')):
            if volts is None:
                continue  # the sensor dropped out: no sample at all
            msg = Vector3Stamped()
            msg.header.stamp = stamp
            msg.header.frame_id = frame
            msg.vector.x = volts
            pub.publish(msg)
        self.pub_actuator.publish(joint_state(
            out.t_ns, ['his_motor', 'his_piston'], [out.motor_angle_rad, out.piston_m],
            [out.motor_speed_rad_s, out.piston_speed_m_s], [0.0, out.his_moment_nm]))
        for pub, pa, frame in ((self.pub_p1, out.p1_pa, 'his_circuit_p1'),
                               (self.pub_p2, out.p2_pa, 'his_circuit_p2')):
            msg = FluidPressure(fluid_pressure=pa, variance=0.0)
            msg.header.stamp = stamp
            msg.header.frame_id = frame
            pub.publish(msg)

    def _publish_truth(self, out: RigOutputs) -> None:
        self.pub_truth.publish(joint_state(
            out.t_ns, ['roll', 'his_piston', 'his_motor', 'roll_actuator', 'lvdt_left',
                       'lvdt_right', 'drop'],
            [out.roll_rad, out.piston_m, out.motor_angle_rad, 0.0, out.z_left_m, out.z_right_m,
             1.0 if self.rig.drop_active else 0.0],
            [out.roll_rate_rad_s, out.piston_speed_m_s, out.motor_speed_rad_s, 0.0, 0.0, 0.0,
             0.0],
            [out.disturbance_nm - out.his_moment_nm, out.his_moment_nm,
             out.motor_command_rad_s, out.disturbance_nm, 0.0, 0.0, 0.0]))
        self._published += 1

    def _on_diagnostics(self) -> None:
        p = self.binding.value
        # One consistent snapshot: the physics thread steps (t_ns moves) before it publishes
        # and counts the sample; read apart, the stamp ran one sample ahead of the count.
        with self._lock:
            t_ns, published, overruns = self.rig.t_ns, self._published, self._overruns
            misses = self._lockstep_misses
        wall_s = (self._wall.now().nanoseconds - self._wall_start) / 1e9
        sim_s = (t_ns - self._sim_start) / 1e9
        gate = self.rig.command_gate
        level = DiagnosticStatus.OK
        message = 'running'
        if gate.timed_out:
            level, message = DiagnosticStatus.WARN, 'speed command timed out: motor stopped'
        last_error = self._refusals.take_last()
        if last_error:
            level, message = DiagnosticStatus.WARN, last_error
        arr = DiagnosticArray()
        arr.header.stamp = ns_to_stamp(t_ns)
        arr.status.append(diag_status('sim_rig: rig', 'sim_rig', level, message, {
            'sim_time_s': f'{t_ns / 1e9:.3f}',
            'real_time_factor': f'{sim_s / wall_s:.3f}' if wall_s > 0 else 'n/a',
            'samples_published': published,
            'overruns': overruns,
            'lockstep_misses': misses,
            'commands_rejected': gate.rejected,
            **{f'commands_rejected_{k}': v for k, v in gate.counts.items()},
            'command_timed_out': gate.timed_out,
            'disturbances_rejected': self.rig.disturbance_gate.rejected,
            **{f'disturbances_rejected_{k}': v
               for k, v in self.rig.disturbance_gate.counts.items()},
            'malformed_messages': self._refusals.malformed,
            'fault_left': p.fault_left.mode,
            'fault_right': p.fault_right.mode,
            # rig time (s) from which the current mode applies: a fault's own start
            'fault_left_since_s': f'{self._fault_since["left"] / 1e9:.3f}',
            'fault_right_since_s': f'{self._fault_since["right"] / 1e9:.3f}',
            **self._device_values(),
        }))
        self.pub_diag.publish(arr)

    def _device_values(self) -> dict[str, object]:
        """The simulated devices' figures for /diagnostics (none without devices)."""
        d = self.devices
        if d is None:
            return {}
        return {'devices': 'can+iio', 'can_port': d.port, 'iio_device_dir':
                str(d.params.device_dir), 'drive_state': d.drive.state,
                'drive_rpdos': d.commands_received(), 'drive_tpdos': d.drive.tpdo_count,
                'drive_fault': self.binding.value.device_faults.drive,
                'drive_commanded_rad_s': f'{d.command():.4f}'}


def main(args: list[str] | None = None) -> None:
    """Run ``sim_rig`` until Ctrl-C or shutdown."""
    run_node('sim_rig', SimRigNode, args)
