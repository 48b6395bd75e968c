"""``his_experiment``: the paper's experiment on the simulated rig, through the node graph.

Stage by stage (each says what it waits for):
 1. start the graph as separate processes, as a launch file would: ``sim_rig`` (sim time on
    ``/clock`` in lock step with the controller), ``lvdt_left``, ``lvdt_right``,
    ``roll_estimator``, ``lqr_controller`` (managed node, autostarted, passive);
 2. identify the open loop with FVI (``fvi_sweep``, multisine 0.1-10 Hz, controller passive)
    and write the identified model;
 3. design the moderate and aggressive LQR from that model: the estimator restarts on it and
    the controller redesigns its gains;
 4. drop tests, step and release, each passive, moderate and aggressive: the job switches the
    controller's mode and preset through its parameters, resets the rig, starts the drop
    through the rig's service and records the topics;
 5. identify the closed loop (disturbance -> roll) for both presets with the same sweep;
 6. the report: every number of this run beside the paper's, and the figures.

Ctrl-C stops every child process; a failed stage exits non-zero with the reason.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.qos import QoSProfile, ReliabilityPolicy
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import FluidPressure, JointState

from his_control.analysis.experiment_report import DropRun, Identification, write_report
from his_control.analysis.output_dir import OutputDirError, make_output_dir, plan_output_dir
from his_control.core.model_io import load_model
from his_control.core.closed_loop import DropTrace
from his_control.domains import claim_domain
from his_control.orchestration.description import lockstep_rig, start_loop, start_node
from his_control.orchestration.graph import Graph
from his_control.orchestration.harness import GraphProbe
from his_control.orchestration.operator import StageError
from his_control.core.errors import MessageError
from his_control.ros.msgs import RefusalLog, joint_value, joint_values, stamp_to_ns
from his_control.core.units import NS

#: The report folder when --out is not given (taken: the first free report_N beside it).
DEFAULT_OUT = Path('report')
#: (label, controller mode, preset) of the drop runs, in order
RUNS = (('passive', 'passive', 'moderate'), ('moderate', 'active', 'moderate'),
        ('aggressive', 'active', 'aggressive'))


@dataclass
class Recording:
    """What the job's own node heard, per topic: (stamp ns, values...)."""

    truth: list[tuple[float, ...]] = field(default_factory=list)
    estimate: list[tuple[float, ...]] = field(default_factory=list)
    command: list[tuple[float, ...]] = field(default_factory=list)
    pressure: dict[str, list[tuple[float, ...]]] = field(
        default_factory=lambda: {'p1': [], 'p2': []})

    def clear(self) -> None:
        self.truth.clear()
        self.estimate.clear()
        self.command.clear()
        for v in self.pressure.values():
            v.clear()


class Operator(GraphProbe):
    """The job's node: drives the graph (the harness's GraphProbe: services, parameters,
    the /diagnostics table) and records its topics."""

    def __init__(self, ctx: Context, graph: Graph) -> None:
        super().__init__(ctx, graph, 'his_experiment')
        self.rec = Recording()
        self.refusals = RefusalLog(self.node.get_logger())   # malformed messages, counted
        sub = self.node.create_subscription
        # A deep queue: the job records every sample even when it is busy for a moment.
        qos = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
        sub(JointState, 'sim/truth', self._on_truth, qos)
        sub(JointState, 'roll/estimate', self._on_estimate, qos)
        sub(JointState, 'actuator/speed_cmd', self._on_command, qos)
        for name in ('p1', 'p2'):
            sub(FluidPressure, f'his/pressure/{name}', self._pressure(name), qos)
        self.fvi: dict[str, str] = {}
        sub(DiagnosticStatus, 'fvi/progress', self._on_fvi, qos)

    def _on_truth(self, msg: JointState) -> None:
        try:
            roll, piston, drop = joint_values(msg, ('roll', 'his_piston', 'drop'), 'position')
            speed = joint_value(msg, 'his_motor', 'velocity')
        except MessageError as exc:
            self.refusals.note('sim/truth', exc)
            return
        # roll, piston, motor speed, drop flag
        self.rec.truth.append((stamp_to_ns(msg.header.stamp), roll, piston, speed, drop))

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

    def rig_time_ns(self) -> int:
        """The newest rig time heard."""
        return int(self.rec.truth[-1][0]) if self.rec.truth else 0

    def wait_rig_time(self, what: str, t_ns: int) -> None:
        """Wait until the rig's time passes ``t_ns``, as long as it keeps advancing: in lock
        step the rig's pace is the loop's round trip, which a slow or loaded machine
        stretches many times over (seen: under a quarter of real time), so no total is
        set; a rig whose time stands still for 30 s ends the job."""
        self.wait(what, lambda: self.rig_time_ns() >= t_ns, 30.0, progress=self.rig_time_ns)


def _progress(msg: str) -> None:
    print(f'[his_experiment] {msg}', flush=True)


def start_graph(graph: Graph, rtf: float) -> None:
    """Start the five node processes with their config files."""
    sim_time = rtf != 1.0
    common = {'use_sim_time': sim_time, **_sim_executor(rtf)}
    # In sim time the rig runs in lock step with the controller: it waits for the command of
    # each sample, so the graph's latency does not grow with the speed-up.
    rig = lockstep_rig(2.0, rtf) if sim_time else {}
    start_loop(graph, common=common, rig={**rig, **_sim_executor(rtf)},
               names=('sim_rig', 'lvdt_left', 'lvdt_right'))
    start_estimator(graph, rtf, None)
    start_node(graph, 'lqr_controller', params={**common, 'autostart': True, 'mode': 'passive'})


def _sim_executor(rtf: float) -> dict[str, object]:
    """In sim time the loop's nodes spin the single-threaded executor. On the events
    executor the lock-stepped loop runs so much faster that sim time outruns what the
    single-threaded ``fvi_sweep`` can take in of ``sim/truth``, and the sweep aborts ('roll
    measurement lost'). Real time keeps the nodes' default."""
    return {'executor': 'single'} if rtf != 1.0 else {}


def start_estimator(graph: Graph, rtf: float, model_file: str | None) -> None:
    """Start roll_estimator (on ``model_file`` if given, else its configured model)."""
    params: dict[str, object] = {'use_sim_time': rtf != 1.0, **_sim_executor(rtf)}
    if model_file is not None:
        params['model_file'] = model_file
    start_node(graph, 'roll_estimator', params=params)


def run_fvi(op: Operator, label: str, out: Path, args: argparse.Namespace, rtf: float,
            num_order: int, den_order: int,
            params: Mapping[str, object] | None = None) -> Path:
    """One multisine sweep with ``fvi_sweep`` (its own process); its result folder.
    ``params``: more of its parameters (e.g. the measured moment's topic on the real rig)."""
    op.fvi.clear()
    proc = start_node(op.graph, 'fvi_sweep', params={
        'use_sim_time': rtf != 1.0, 'autostart': True, 'excitation': 'multisine',
        'count': args.fvi_lines, 'f_min_hz': args.fvi_fmin, 'f_max_hz': 10.0,
        'measure_periods': args.fvi_periods, 'settle_min_s': args.fvi_settle,
        'input_source': 'joint_state', 'model_units': 'paper', 'output_dir': str(out),
        'reference_model': 'models/paper_t0.yaml', 'fit.num_order': num_order,
        'fit.den_order': den_order, **(params or {})})
    last = [0.0]

    def finished() -> bool:
        state = op.fvi.get('state', '')
        if time.monotonic() - last[0] > 10.0 and state == 'running':
            last[0] = time.monotonic()
            _progress(f'  {label}: sweep running, {op.fvi.get("time_left_s", "?")} s of rig '
                      f'time left, peak roll {op.fvi.get("peak_roll_deg", "?")} deg')
        return state in ('done', 'aborted') and bool(op.fvi.get('output'))
    op.wait(f'the {label} sweep to finish', finished, 60.0, progress=op.rig_time_ns)
    op.graph.stop_node(proc)
    if op.fvi['state'] != 'done':
        raise StageError(f'{label} sweep aborted: {op.fvi.get("reason") or op.fvi["message"]}')
    folder = Path(op.fvi['output'])
    if not (folder / 'model.yaml').is_file():
        raise StageError(f'{label} sweep wrote no model in {folder}: see {folder}/report.md')
    return folder


def run_drop(op: Operator, label: str, mode: str, ctrl_mode: str, preset: str,
             duration_s: float) -> DropTrace:
    """One drop test through the graph; the trace from the drop instant."""
    op.set_params('lqr_controller', {'mode': 'passive', 'design.preset': preset})
    op.set_params('sim_rig', {'drop.mode': mode})
    op.trigger(op.reset)
    t_reset = op.rig_time_ns()
    op.wait_rig_time('the rig and the estimate to settle after a reset', t_reset + NS)
    if mode == 'step' and ctrl_mode == 'active':
        op.set_params('lqr_controller', {'mode': 'active'})
    op.rec.clear()
    msg = op.trigger(op.drop)
    op.wait('the drop instant in sim/truth', lambda: any(r[4] > 0.5 for r in op.rec.truth),
            30.0, progress=op.rig_time_ns)
    if mode == 'release' and ctrl_mode == 'active':
        # Engage at the release: held by the crane, an active loop winds its integral up.
        op.set_params('lqr_controller', {'mode': 'active'})
    t0 = next(r[0] for r in op.rec.truth if r[4] > 0.5)
    _progress(f'  {label}: {msg}; recording {duration_s:.0f} s of rig time')
    op.wait_rig_time(f'{duration_s:.0f} s of rig time after the {label} {mode} drop',
                     int(t0 + duration_s * NS))
    return _trace(op.rec, label, t0, mode)


def _trace(rec: Recording, label: str, t0: float, mode: str) -> DropTrace:
    truth = np.array([r for r in rec.truth if r[0] >= t0])
    t = truth[:, 0]

    def on_truth_times(rows: list[tuple[float, ...]], col: int) -> np.ndarray:
        if not rows:
            return np.full(t.size, math.nan)
        a = np.array(rows)
        order = np.argsort(a[:, 0], kind='stable')
        return np.interp(t, a[order, 0], a[order, col], left=math.nan, right=math.nan)

    p = np.fmax(on_truth_times(rec.pressure['p1'], 1), on_truth_times(rec.pressure['p2'], 1))
    p = np.where(np.isfinite(p), p, np.nanmax(p) if np.any(np.isfinite(p)) else math.nan)
    est_valid = on_truth_times(rec.estimate, 2)
    est = np.where(est_valid > 0.5, on_truth_times(rec.estimate, 1), math.nan)
    drop_value = float(truth[0, 1]) if mode == 'release' else math.nan
    return DropTrace(label, (t - t0) / NS, truth[:, 1], est, on_truth_times(rec.command, 1),
                     truth[:, 2], truth[:, 3], p, drop_value)


def main(argv: list[str] | None = None) -> int:
    """Run the job; returns the process exit code."""
    parser = argparse.ArgumentParser(prog='his_experiment', description=__doc__.split('\n')[0])
    parser.add_argument('--real-time', action='store_true',
                        help='run the rig in real time (default: sim time, faster)')
    parser.add_argument('--speed', type=float, default=2.0,
                        help='real-time factor of the simulated rig (default 2)')
    parser.add_argument('--duration', type=float, default=8.0,
                        help='rig seconds recorded after each drop (default 8)')
    parser.add_argument('--modes', default='step,release',
                        help='drop modes to run, comma separated (default step,release)')
    parser.add_argument('--fvi-lines', type=int, default=20,
                        help='multisine lines, log-spaced (default 20)')
    parser.add_argument('--fvi-fmin', type=float, default=0.1,
                        help='lowest identified frequency, Hz (default 0.1)')
    parser.add_argument('--fvi-periods', type=int, default=2,
                        help='multisine periods measured (default 2)')
    parser.add_argument('--fvi-settle', type=float, default=6.0,
                        help='rig seconds the sweep waits before measuring (default 6)')
    parser.add_argument('--no-fvi', action='store_true',
                        help='skip the identification stages (design from the paper\'s T0)')
    parser.add_argument('--out', type=Path, default=None,
                        help='report folder, new or empty (default ./report, or the first '
                        'free ./report_N: a report is never overwritten)')
    parser.add_argument('--domain', type=int, default=None,
                        help='ROS_DOMAIN_ID for the graph (default: derived from the pid)')
    args = parser.parse_args(argv)
    if not (args.duration > 0 and math.isfinite(args.duration)):
        parser.error('--duration must be a positive number of seconds')
    if not (0.1 <= args.speed <= 20):
        parser.error('--speed must be between 0.1 and 20')
    if not (2 <= args.fvi_lines <= 200 and 0.01 <= args.fvi_fmin <= 5.0 and
            1 <= args.fvi_periods <= 50 and 0.0 <= args.fvi_settle <= 600.0):
        parser.error('--fvi-lines 2..200, --fvi-fmin 0.01..5 Hz, --fvi-periods 1..50, '
                     '--fvi-settle 0..600 s')
    modes = [m.strip() for m in args.modes.split(',') if m.strip()]
    if not modes or any(m not in ('step', 'release') for m in modes):
        parser.error('--modes takes step and/or release')
    # Checked last: a refused command line creates no folder.
    try:
        args.out = make_output_dir(plan_output_dir(args.out or DEFAULT_OUT,
                                                   default=args.out is None))
    except OutputDirError as exc:
        parser.error(str(exc))
    rtf = 1.0 if args.real_time else args.speed
    claim = claim_domain(preferred=args.domain)
    domain = claim.domain_id
    if args.domain is not None and domain != args.domain:
        parser.error(f'--domain {args.domain} is in use by another his_control process')
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    op = None
    started = time.monotonic()
    try:
        with Graph(domain, args.out / 'logs') as graph:
            _progress(f'stage 1/6: starting the graph (domain {domain}, '
                      f'{"real time" if rtf == 1.0 else f"sim time x{rtf:g}"})')
            start_graph(graph, rtf)
            op = Operator(ctx, graph)
            op.wait('sim_rig services and parameters', op.ready, 60.0)
            op.wait('a valid roll estimate', lambda: bool(op.rec.estimate)
                    and op.rec.estimate[-1][2] > 0.5, 60.0)
            ident = Identification()
            if not args.no_fvi:
                _progress('stage 2/6: identifying the open loop (multisine, controller '
                          'passive)')
                op.set_params('lqr_controller', {'mode': 'passive'})
                ident.open_loop = run_fvi(op, 'open-loop', args.out / 'fvi', args, rtf, 1, 2)
                model_file = str((ident.open_loop / 'model.yaml').resolve())
                ident.model = load_model(model_file)
                _progress(f'  identified {ident.model.tf} ({ident.model.output_unit} per '
                          f'{ident.model.input_unit})')
                _progress('stage 3/6: designing from the identified model (estimator '
                          'restarts on it, controller redesigns)')
                est = next(p for p in graph.nodes if p.name == 'roll_estimator')
                graph.stop_node(est)
                op.rec.estimate.clear()
                start_estimator(graph, rtf, model_file)
                op.set_params('lqr_controller', {'model_file': model_file})
                op.wait('a valid roll estimate on the identified model',
                        lambda: bool(op.rec.estimate) and op.rec.estimate[-1][2] > 0.5, 60.0)
            runs: list[DropRun] = []
            total = len(modes) * len(RUNS)
            for mode in modes:
                for label, ctrl_mode, preset in RUNS:
                    n = len(runs) + 1
                    _progress(f'stage 4/6: drop test {n}/{total}: {mode}, {label}')
                    trace = run_drop(op, label, mode, ctrl_mode, preset, args.duration)
                    runs.append(DropRun(mode, trace))
            if not args.no_fvi:
                for preset in ('moderate', 'aggressive'):
                    _progress(f'stage 5/6: identifying the closed loop, {preset} LQG')
                    op.set_params('lqr_controller', {'mode': 'passive',
                                                     'design.preset': preset})
                    op.trigger(op.reset)
                    op.set_params('lqr_controller', {'mode': 'active'})
                    ident.closed_loop[preset] = run_fvi(op, f'{preset} closed-loop',
                                                        args.out / 'fvi', args, rtf, 1, 4)
                op.set_params('lqr_controller', {'mode': 'passive'})
            _progress('stage 6/6: report')
            path = write_report(args.out, runs, ident)
            print(path.read_text(), flush=True)
            _progress(f'report written to {path} in {time.monotonic() - started:.0f} s')
        return 0
    except KeyboardInterrupt:
        _progress('interrupted: every node stopped')
        return 130
    except (StageError, RuntimeError, FileNotFoundError) as exc:
        _progress(f'FAILED: {exc}')
        return 1
    finally:
        if op is not None:
            op.close()
        rclpy.try_shutdown(context=ctx)
        claim.release()


def entry() -> None:
    """Console-script entry point."""
    sys.exit(main())
