"""The closed loop through the hardware drivers, as separate processes, on simulated devices.

controller -> ``motor_drive`` -> CAN (socketcand hub on 127.0.0.1) -> simulated CiA 402
drive -> rig physics -> simulated IIO folder -> ``lvdt_driver`` (iio backend) -> estimator ->
controller. ``sim_rig`` runs in devices mode on its own clock in lock step with the drive's
commands (it waits for each command frame), so a loaded machine slows the rig's time rather
than making samples late; every figure is judged in rig time.

The drop tests (step, passive, moderate, aggressive) give the same peaks and settling as the
topic path (its reference bags: 4.560, 4.007 and 2.489 deg; settling 5.00 s passive).
Then the drive's faults, injected in the simulated drive mid-drop (``device_faults.drive``),
each with what the motor did and when, in rig time: the time from the injection to the first
of 20 rig samples in a row at exactly zero applied speed; then the recovery as an operator
does it (clear, ``~/fault_reset`` or deactivate, activate).
"""
from __future__ import annotations

import argparse
import os
import signal
import time
from pathlib import Path
from typing import Any, Iterator


import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('canopen')

from rclpy.context import Context  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from his_control.core.closed_loop import drop_result  # noqa: E402
from his_control.domains import claim_domain  # noqa: E402
from his_control.orchestration.description import (HARDWARE_LOOP, SIM_TIME,  # noqa: E402
                                                   driver_params, free_tcp_port,
                                                   lockstep_rig, rig_devices, start_loop,
                                                   start_node)
from his_control.core.model_io import load_model  # noqa: E402
from his_control.orchestration.experiment import RUNS, Operator, run_drop, run_fvi  # noqa: E402
from his_control.orchestration.graph import Graph  # noqa: E402
from his_control.orchestration.harness import RigClock  # noqa: E402
from his_control.core.units import NS, stamp_ns  # noqa: E402
from his_control.recording.bag_reader import joint_field  # noqa: E402

#: The topic path's drop-test peaks (deg), step drops in lock step, the same sequence (reset,
#: 1 s, 1.5 s of rest, an active controller engaged, the drop) on the configured model: the
#: reference bags the main job recorded (bags/README.md).
TOPIC_PATH_PEAK_DEG = {'passive': 4.560, 'moderate': 4.007, 'aggressive': 2.489}
#: The difference allowed between the two paths (deg): the LVDTs through a 16-bit ADC, the
#: piston position from the drive's encoder, one more process in the loop. The aggressive
#: run saturates the motor (314 rad/s) and its peak moves with the state the controller
#: engages in: the topic path itself gave 2.476 to 2.696 deg over the runs of stop 24, so the
#: two paths are compared within that spread there.
PEAK_TOLERANCE_DEG = {'passive': 0.05, 'moderate': 0.1, 'aggressive': 0.25}
#: The rig's pace at most (sim seconds per wall second), in lock step.
RTF = 4.0
SINGLE = {'executor': 'single'}
#: The controller's parameters in this graph (for a restart after a kill).
CONTROLLER = {**SIM_TIME, **SINGLE, 'autostart': True, 'mode': 'passive'}


ERROR = 2
#: motor_drive's parameters in this graph (for a restart after a kill).
MOTOR_DRIVE: dict[str, object] = {}
#: The graph's simulated IIO device folder and a scratch folder (set by the fixture).
PLACES: dict[str, Path] = {}
#: The open loop the topic path's short main job identifies (deg per kN*m; the same sweep:
#: 10 multisine lines from 0.5 Hz, 3 s settling, 2 periods): (-96.98 s + 10634) /
#: (s^2 + 1.542 s + 176.67), against the paper's (-97.64 s + 10630) / (s^2 + 1.547 s + 176.7).
SWEEP = argparse.Namespace(fvi_lines=10, fvi_fmin=0.5, fvi_periods=2, fvi_settle=3.0)
#: Consecutive rig samples at exactly zero applied speed that count as "the motor stopped".
HOLD = 20


@pytest.fixture(scope='module')
def hardware_graph(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Operator, Graph]]:
    """The hardware loop on simulated devices, the controller passive, the drive enabled
    (once for the module; every test leaves it so)."""
    tmp_path = tmp_path_factory.mktemp('hardware_path')
    port = free_tcp_port()
    iio = tmp_path / 'iio'
    with claim_domain() as claim:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=claim.domain_id)
        op: Operator | None = None
        try:
            with Graph(claim.domain_id, tmp_path / 'logs', env=dict(os.environ)) as graph:
                start_node(graph, 'sim_rig', params={**lockstep_rig(2.0, RTF),
                                                     **rig_devices(iio, port), **SINGLE})
                op = Operator(ctx, graph)
                # The drivers open the devices at start: the rig's IIO folder and CAN hub
                # first (its status says it serves them).
                op.wait('sim_rig serving its devices',
                        lambda: op is not None and op.value('sim_rig: rig', 'can_port') ==
                        str(port), 60.0)
                drivers = driver_params(iio / 'iio:device0', port, lockstep=True)
                PLACES.update(device=iio / 'iio:device0', scratch=tmp_path)
                start_loop(graph, common={**SIM_TIME, **SINGLE}, names=HARDWARE_LOOP[1:],
                           params={**drivers, 'lqr_controller': CONTROLLER})
                MOTOR_DRIVE.update({**SIM_TIME, **SINGLE, **drivers['motor_drive']})
                op.wait('the drive enabled and a valid estimate', lambda: _ready(op), 120.0,
                        progress=op.rig_time_ns)
                yield op, graph
        finally:
            if op is not None:
                op.close()
            rclpy.try_shutdown(context=ctx)


def _ready(op: Operator) -> bool:
    """The drive enabled and a valid estimate; fails at once when motor_drive stopped the
    motor for a fault (a wait on progress would otherwise crawl on)."""
    fault = op.value('motor_drive: drive', 'fault')
    assert fault in (None, 'none'), f'motor_drive stopped for a fault at start: {fault}'
    return op.value('motor_drive: drive', 'drive_state') == 'operation_enabled' and \
        bool(op.rec.estimate) and op.rec.estimate[-1][2] > 0.5


def test_drop_tests_through_the_hardware_path(hardware_graph: tuple[Operator, Any]) -> None:
    op, graph = hardware_graph
    traces = {label: run_drop(op, label, 'step', ctrl_mode, preset, 8.0)
              for label, ctrl_mode, preset in RUNS}
    # The drive followed throughout: never stopped for a fault.
    assert op.value('motor_drive: drive', 'faults') == '0', op.latest('motor_drive: drive')
    # Settling within the passive run's band (2 % of its event), as the main job reports it.
    band = drop_result(traces['passive'], 'step').metrics.band
    results = {label: drop_result(t, 'step', band_abs_deg=band) for label, t in traces.items()}
    print()
    for label, r in results.items():
        m = r.metrics
        print(f'hardware path, step drop, {label}: peak {m.peak:.3f} deg (topic path '
              f'{TOPIC_PATH_PEAK_DEG[label]:.3f}, difference '
              f'{m.peak - TOPIC_PATH_PEAK_DEG[label]:+.3f}), settling {m.settling_time_s} s, '
              f'travel {r.max_travel_m * 1000:.2f} mm, estimate rms '
              f'{r.estimate_rms_error_rad:.2e} rad')
    passive = results['passive'].metrics
    assert passive.settling_time_s is not None and abs(passive.settling_time_s - 5.0) < 0.2
    for label, r in results.items():
        assert abs(r.metrics.peak - TOPIC_PATH_PEAK_DEG[label]) < PEAK_TOLERANCE_DEG[label], \
            label
    for label in ('moderate', 'aggressive'):
        active = results[label]
        assert active.metrics.settling_time_s is not None
        assert active.metrics.settling_time_s < 0.8 * passive.settling_time_s
        assert active.max_travel_m > 0.0
        assert active.estimate_rms_error_rad < 2e-3
    graph.check_alive()


def test_fvi_through_the_roll_actuator_and_its_load_cell(
        hardware_graph: tuple[Operator, Any]) -> None:
    """The open-loop FVI as on the rig: ``fvi_sweep``'s moment -> ``roll_actuator`` -> its
    IIO DAC -> the rig's physics -> the load cell on an IIO ADC -> ``roll_actuator``'s
    ``disturbance/measured`` (the sweep's measured input) and the LVDTs -> estimator ->
    ``roll/measured``. The DAC is refreshed at 200 Hz of wall time while the rig runs up to
    4 x real time, so the moment is a staircase; the sweep works on the measured moment, so
    the identified model is the topic path's (which used the moment the rig applied)."""
    op, graph = hardware_graph
    # The open loop: the controller passive, the rig back at rest (a drop test before may
    # have left it dropped, under the aggressive preset).
    op.set_params('lqr_controller', {'mode': 'passive'})
    op.trigger(op.reset)
    device = str(PLACES['device'])
    actuator = start_node(graph, 'roll_actuator', params={
        **SIM_TIME, **SINGLE, 'autostart': True, 'dac.device_dir': device,
        'load_cell.device_dir': device})
    try:
        op.wait('roll_actuator active, its load cell read', lambda: op.value(
            'roll_actuator: load_cell', 'state') == 'ok' and op.value(
            'roll_actuator: actuator', 'lifecycle_state') == 'active', 60.0,
            progress=op.rig_time_ns)
        folder = run_fvi(op, 'hardware open-loop', PLACES['scratch'] / 'fvi', SWEEP, RTF, 1, 2,
                         params={**SINGLE, 'input_topic': 'disturbance/measured',
                                 'input_joint': 'roll_actuator'})
    finally:
        graph.stop_node(actuator)
    tf = load_model(folder / 'model.yaml').tf
    num, den = np.asarray(tf.num) / tf.den[0], np.asarray(tf.den) / tf.den[0]
    print(f'\nhardware path, open-loop FVI: ({num[0]:.2f} s + {num[1]:.0f}) / '
          f'(s^2 + {den[1]:.3f} s + {den[2]:.2f})')
    # As tight as the main job's short run on the topic path (tests/e2e/test_experiment).
    assert abs(den[2] / 176.7 - 1) < 0.01 and abs(num[-1] / 10630.0 - 1) < 0.02
    assert abs(den[1] / 1.547 - 1) < 0.1 and abs(num[0] / -97.64 - 1) < 0.15
    assert op.value('motor_drive: drive', 'faults') == '0'
    graph.check_alive()


Row = tuple[int, float, float]
_WATCH: dict[int, tuple[list[Row], Any]] = {}


def _watch(op: Operator) -> tuple[list[Row], Any]:
    """The applied speed of every rig sample from now on (recorded once per operator) and a
    client of motor_drive's ~/fault_reset."""
    if id(op) not in _WATCH:
        _WATCH[id(op)] = (op.record(JointState, 'sim/truth', _applied, check_finite=False),
                          op.node.create_client(Trigger, 'motor_drive/fault_reset'))
    return _WATCH[id(op)]


def _applied(msg: JointState) -> Row:
    """(stamp, the motor speed command the rig applied, receipt monotonic s) of a sim/truth
    sample."""
    return (stamp_ns(msg.header.stamp), float(joint_field(msg, 'his_motor', 'effort')),
            time.monotonic())


def _stopped_from(rows: list[Row], since_ns: int) -> tuple[int, float] | None:
    """The stamp from which the applied speed is exactly zero for HOLD samples and when that
    sample was heard (an upper bound of when it happened), or None."""
    run = 0
    for i, (t, u, _rx) in enumerate(rows):
        if t < since_ns:
            continue
        run = run + 1 if u == 0.0 else 0
        if run >= HOLD:
            return rows[i - HOLD + 1][0], rows[i - HOLD + 1][2]
    return None


@pytest.fixture
def drive_ready(hardware_graph: tuple[Operator, Graph]) -> tuple[Operator, Graph]:
    """The graph as every test leaves it (the drive enabled under a live controller), put
    back first if an earlier test failed before its own recovery: one failure stays one
    (CI once saw the fault test fail and the five after it find the drive still faulted)."""
    op, graph = hardware_graph
    _, fault_reset = _watch(op)
    for name, status, params in (('motor_drive', 'motor_drive: drive', MOTOR_DRIVE),
                                 ('lqr_controller', 'lqr_controller: controller', CONTROLLER)):
        if not any(p.name == name and p.alive() for p in graph.nodes):
            for dead in [p for p in graph.nodes if p.name == name]:
                graph.stop_node(dead)
            print(f'\n(restarting {name}, which an earlier test left dead)')
            rx = time.monotonic()
            start_node(graph, name, params=params)
            op.wait(f'the new {name} heard', lambda status=status, rx=rx: bool(
                op.diags_of(status, rx)), 60.0)
    if op.value('motor_drive: drive', 'fault') in (None, 'none') and \
            op.value('motor_drive: drive', 'drive_state') == 'operation_enabled':
        return op, graph
    print('\n(recovering the drive, which an earlier test left stopped)')
    op.set_params('sim_rig', {'device_faults.drive': 'none'})
    op.wait('the fault_reset service', fault_reset.service_is_ready, 30.0)
    if op.value('motor_drive: drive', 'fault') not in (None, 'none'):
        op.trigger(fault_reset)
    op.lifecycle('motor_drive', 'deactivate')          # refused when already inactive
    op.trigger(op.reset)
    op.wait('motor_drive to activate', lambda: op.lifecycle('motor_drive', 'activate'), 60.0)
    op.wait('the drive enabled', lambda: op.value(
        'motor_drive: drive', 'drive_state') == 'operation_enabled', 30.0)
    return op, graph


#: motor_drive's supervision timeouts in this graph (driver_params(lockstep=True), wall
#: time; on the rig config/motor_drive.yaml has 0.5 s and 0.1 s).
DRIVERS = driver_params('.', 1, lockstep=True)['motor_drive']
HEARTBEAT_S = float(DRIVERS['canopen.heartbeat_timeout_s'])
PDO_S = float(DRIVERS['canopen.pdo_timeout_s'])
HOST_S = int(DRIVERS['canopen.host_heartbeat_timeout_ms']) / 1000.0
#: Wall time allowed beyond a supervision timeout: polls and scheduling, and the lock-stepped
#: rig's pace (the stop is seen when the rig applies it: at a quarter of real time, as on a
#: loaded machine, half a second of rig time is two of wall time).
SLACK_S = 3.0
#: (the injected fault, what motor_drive says, how it is recovered, the bound on the time
#: from the injection to the motor stopped: in rig time for the drive's own reaction (the
#: next sample), in wall time for motor_drive's supervision, whose timeouts run on the
#: steady clock, plus SLACK_S)
FAULTS = (
    ('fault', 'EMCY', 'fault_reset', 0.05, None),
    ('heartbeat_stop', 'heartbeat', 'reactivate', None, HEARTBEAT_S + SLACK_S),
    ('pdo_stop', 'PDO', 'reactivate', None, PDO_S + SLACK_S),
    # off the bus: motor_drive sees its feedback PDOs stop first (1 s; its heartbeat at
    # 2 s), but the drive is deaf to its quick stop: it stops by itself when it misses the
    # host's heartbeat (2 s), and the lock-stepped rig, waiting for the deaf drive's command
    # frames, steps on then
    ('mute', 'PDO', 'reactivate', None, HOST_S + SLACK_S),
)


@pytest.mark.parametrize('kind,says,recovery,rig_bound_s,wall_bound_s', FAULTS,
                         ids=[f[0] for f in FAULTS])
def test_drive_faults_stop_the_motor_and_recover(
        drive_ready: tuple[Operator, Any], kind: str, says: str, recovery: str,
        rig_bound_s: float | None, wall_bound_s: float | None) -> None:
    op, graph = drive_ready
    applied, fault_reset = _watch(op)
    clock = RigClock(op, lambda: applied[-1][0] if applied else 0, 60.0)
    op.set_params('lqr_controller', {'mode': 'passive', 'design.preset': 'moderate'})
    op.trigger(op.reset)
    clock.spin(1.0)
    op.set_params('lqr_controller', {'mode': 'active'})
    op.trigger(op.drop)
    clock.until('the motor driven by the loop',
                lambda: any(abs(r[1]) > 1.0 for r in applied[-10:]), 5.0)
    t_lo, rx = clock.now_ns(), time.monotonic()
    op.set_params('sim_rig', {'device_faults.drive': kind})
    t_hi = clock.rig_time_after()
    status = _error(op, rx, says)
    clock.spin(1.0)
    stop = _stopped_from(applied, t_lo)
    assert stop is not None, f'{kind}: the motor never stopped'
    t_stop, rx_stop = stop
    print(f'\n{kind}: motor_drive said {status!r}; the motor stopped '
          f'{max(0, t_stop - t_hi) / NS:.3f}-{(t_stop - t_lo) / NS:.3f} s of rig time, '
          f'at most {rx_stop - rx:.3f} s of wall time after the injection')
    if rig_bound_s is not None:
        assert (t_stop - t_hi) / NS < rig_bound_s
    if wall_bound_s is not None:
        assert rx_stop - rx < wall_bound_s
    # Stays stopped while the fault lasts: nothing but zero applied since.
    clock.spin(0.5)
    assert all(r[1] == 0.0 for r in applied if r[0] >= t_stop)

    # Recovery, as an operator does it.
    op.set_params('sim_rig', {'device_faults.drive': 'none'})
    if recovery == 'fault_reset':
        op.wait('the fault_reset service', fault_reset.service_is_ready, 20.0)
        op.trigger(fault_reset)
    else:
        assert op.lifecycle('motor_drive', 'deactivate')
    op.trigger(op.reset)
    op.wait('motor_drive to activate again', lambda: op.lifecycle('motor_drive', 'activate'),
            30.0, progress=clock.heard_ns)
    # Statuses come at 1 Hz of wall time: waits on them are in wall time.
    op.wait('the drive enabled again', lambda: op.value(
        'motor_drive: drive', 'drive_state') == 'operation_enabled', 30.0)
    op.trigger(op.drop)
    t_back = clock.now_ns()
    clock.until('the loop driving the motor again', lambda: any(
        abs(r[1]) > 1.0 for r in applied[-10:] if r[0] > t_back), 5.0)
    graph.check_alive()


def _error(op: Operator, rx: float, says: str) -> str:
    """The first ERROR of motor_drive heard after ``rx`` whose message holds ``says``."""
    def found() -> str | None:
        return next((d.message for d in op.diags_of('motor_drive: drive', rx)
                     if d.level == ERROR and says.lower() in d.message.lower()), None)
    # motor_drive says a fault with the stop, its supervision runs on the steady clock: a
    # wait in wall time (in rig time, the lock-stepped rig running ahead at RTF could end it
    # before a loaded motor_drive has said it).
    op.wait(f'motor_drive to say ERROR {says!r}', lambda: found() is not None, 30.0)
    message = found()
    assert message is not None
    return message


def _drive_loop(op: Operator, clock: RigClock, applied: list[Row]) -> None:
    """Reset, the controller active, a drop: the loop drives the motor hard."""
    op.set_params('lqr_controller', {'mode': 'passive', 'design.preset': 'moderate'})
    op.trigger(op.reset)
    clock.spin(1.0)
    op.set_params('lqr_controller', {'mode': 'active'})
    op.trigger(op.drop)
    clock.until('the motor driven by the loop',
                lambda: any(abs(r[1]) > 1.0 for r in applied[-10:]), 5.0)


def test_motor_drive_killed_the_drive_stops_by_itself(
        drive_ready: tuple[Operator, Any]) -> None:
    """SIGKILL of motor_drive mid-drop: no quick stop is sent, the drive's heartbeat
    consumer (0x1016, configured at configure) stops the motor; a new motor_drive takes the
    drive back."""
    op, graph = drive_ready
    applied, _ = _watch(op)
    clock = RigClock(op, lambda: applied[-1][0] if applied else 0, 60.0)
    _drive_loop(op, clock, applied)
    proc = next(p for p in graph.nodes if p.name == 'motor_drive')
    t_lo, rx = clock.now_ns(), time.monotonic()
    os.killpg(proc.popen.pid, signal.SIGKILL)
    assert proc.popen.wait(timeout=10) == -signal.SIGKILL
    graph.stop_node(proc)
    op.wait('sim_rig to report the drive stopped', lambda: op.value(
        'sim_rig: rig', 'drive_state') in ('quick_stop_active', 'fault', 'switch_on_disabled')
        and (d := op.latest('sim_rig: rig')) is not None and d.rx > rx, 30.0)
    clock.spin(0.5)
    stop = _stopped_from(applied, t_lo)
    assert stop is not None, 'the motor never stopped'
    t_stop, rx_stop = stop
    print(f'\nmotor_drive killed: the drive stopped the motor by itself '
          f'({op.value("sim_rig: rig", "drive_state")}) at most {rx_stop - rx:.3f} s of wall '
          f'time after the kill (host heartbeat timeout '
          f'{MOTOR_DRIVE["canopen.host_heartbeat_timeout_ms"]} ms)')
    assert rx_stop - rx < int(MOTOR_DRIVE['canopen.host_heartbeat_timeout_ms']) / 1000 + SLACK_S
    # A new motor_drive configures, enables and drives the motor again.
    start_node(graph, 'motor_drive', params=MOTOR_DRIVE)
    op.wait('the new motor_drive to enable the drive', lambda: op.value(
        'sim_rig: rig', 'drive_state') == 'operation_enabled', 60.0, progress=clock.heard_ns)
    _drive_loop(op, clock, applied)
    graph.check_alive()


def test_controller_killed_motor_drive_times_the_command_out(
        drive_ready: tuple[Operator, Any]) -> None:
    """SIGKILL of the controller mid-drop: motor_drive's own command timeout sends 0."""
    op, graph = drive_ready
    applied, _ = _watch(op)
    clock = RigClock(op, lambda: applied[-1][0] if applied else 0, 60.0)
    _drive_loop(op, clock, applied)
    proc = next(p for p in graph.nodes if p.name == 'lqr_controller')
    t_lo, rx = clock.now_ns(), time.monotonic()
    os.killpg(proc.popen.pid, signal.SIGKILL)
    assert proc.popen.wait(timeout=10) == -signal.SIGKILL
    graph.stop_node(proc)
    # Without commands the lock-stepped rig steps once per lockstep timeout (2 s of wall
    # time): the stop is judged on the wall clock, by what the drive is told (sim_rig's
    # status, once a second: an upper bound).

    def told_zero() -> bool:
        d = op.latest('sim_rig: rig')
        return d is not None and d.rx > rx and \
            float(d.values.get('drive_commanded_rad_s', 'nan')) == 0.0
    op.wait('the drive told speed 0', told_zero, 30.0)
    rx_zero = op.latest('sim_rig: rig').rx
    op.wait('motor_drive to report the timeout', lambda: any(
        d.values.get('reason') == 'timeout' for d in op.diags_of('motor_drive: drive', rx)),
        30.0)
    print(f'\ncontroller killed: motor_drive timed the command out and sent 0; the drive was '
          f'told 0 at most {rx_zero - rx:.3f} s of wall time after the kill')
    assert rx_zero - rx < 0.1 + 2.0           # command_timeout_s, a status period, a margin
    assert t_lo > 0
    start_node(graph, 'lqr_controller', params=CONTROLLER)
    op.wait('the new controller to command', lambda: op.value(
        'motor_drive: drive', 'reason') != 'timeout', 60.0, progress=clock.heard_ns)
    _drive_loop(op, clock, applied)
    graph.check_alive()
