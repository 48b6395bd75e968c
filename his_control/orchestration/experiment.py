"""``his_experiment``: the paper's experiment on the simulated or the hardware rig, through the
node graph, every stage recorded; the report computed from the recordings.

Stages (``--stages`` picks groups: open_loop, drops, closed_loop):
 1. the graph: ``--rig sim`` starts ``sim_rig`` (sim time on ``/clock`` in lock step with the
    controller) and the loop; ``--rig hardware`` starts the hardware drivers instead (or
    ``--attach`` uses a graph that runs already) and waits for the drive and the roll
    actuator to be enabled (:mod:`his_control.orchestration.rigs`);
 2. open_loop: identify the open loop with ``fvi_sweep`` (multisine 0.1-10 Hz, controller
    passive); the estimator restarts on the identified model and the controller redesigns
    its moderate and aggressive LQR from it;
 3. drops: step and release drop tests, each passive, moderate and aggressive (the
    simulated rig drops through its service; on the hardware rig the operator drops the load
    and the job finds the drop in the measured roll);
 4. closed_loop: identify the closed loop (disturbance -> roll) for both presets;
 5. the report, from the stages' bags (:func:`his_control.analysis.run_report.build_report`).

Each stage that moves the rig is recorded by ``mcap_recorder`` into ``<run>/bags/NN_<stage>``
(:class:`~his_control.orchestration.stage_recorder.StageRecorder`); ``<run>/run.yaml`` lists
the stages as they run. ``his_experiment --report-only RUN`` writes the report again from the
run folder alone; ``--run RUN`` adds stages to an earlier run folder (a stage run again gets a
new bag; the report uses the newest of each).

On any failure or Ctrl-C the job makes the rig safe (a sweep aborted with its moment ramped to
zero, the controller passive, on the hardware rig the motor standing still), stops the nodes
it started and exits non-zero with the reason.
"""
from __future__ import annotations

import argparse
import datetime
import math
import os
import signal
import sys
import time
from functools import partial
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import rclpy
from rclpy.context import Context

from his_control import __version__
from his_control.analysis.fvi_bag import SweepBagError, sweep_from_bag
from his_control.analysis.fvi_report import analyse_points
from his_control.analysis.output_dir import OutputDirError, make_output_dir, plan_output_dir
from his_control.analysis.run_report import (TOPICS, DropRows, RunFolderError, RunManifest,
                                             Stage, build_report, load_manifest, trace_of)
from his_control.core.closed_loop import DropTrace
from his_control.core.errors import HisControlError
from his_control.core.model_io import load_model
from his_control.domains import claim_domain
from his_control.orchestration.description import start_node
from his_control.orchestration.graph import Graph
from his_control.orchestration.operator import INTERRUPT, StageError
from his_control.orchestration.rigs import (HardwareRig, Operator, SimRig, progress,
                                            sim_executor, start_estimator)
from his_control.orchestration.stage_recorder import StageRecorder
from his_control.recording.bag_reader import read_bag

__all__ = ['DEFAULT_OUT', 'RUNS', 'Operator', 'main', 'run_drop', 'run_fvi', 'start_graph']

#: The report folder when --out is not given (taken: the first free report_N beside it).
DEFAULT_OUT = Path('report')
#: (label, controller mode, preset) of the drop runs, in order
RUNS = (('passive', 'passive', 'moderate'), ('moderate', 'active', 'moderate'),
        ('aggressive', 'active', 'aggressive'))
STAGE_GROUPS = ('open_loop', 'drops', 'closed_loop')
Rig = SimRig | HardwareRig


def start_graph(graph: Graph, rtf: float) -> None:
    """The simulated rig's five node processes with their config files (sim time when
    ``rtf`` is not 1)."""
    SimRig(argparse.Namespace(), rtf).start(graph)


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
            progress(f'  {label}: sweep running, {op.fvi.get("time_left_s", "?")} s of rig '
                     f'time left, peak roll {op.fvi.get("peak_roll_deg", "?")} deg')
        return state in ('done', 'aborted') and bool(op.fvi.get('output'))
    try:
        op.wait(f'the {label} sweep to finish', finished, 60.0, progress=op.rig_time_ns)
    finally:
        op.graph.stop_node(proc)
    if op.fvi['state'] != 'done':
        raise StageError(f'{label} sweep aborted: {op.fvi.get("reason") or op.fvi["message"]}')
    folder = Path(op.fvi['output'])
    if not (folder / 'model.yaml').is_file():
        raise StageError(f'{label} sweep wrote no model in {folder}: see {folder}/report.md')
    return folder


def run_drop(op: Operator, label: str, mode: str, ctrl_mode: str, preset: str,
             duration_s: float) -> DropTrace:
    """One drop test on the simulated rig (its services), as the job's node heard it; the
    trace from the drop instant."""
    rig = SimRig(argparse.Namespace(), 2.0)
    t0 = rig.drop(op, label, mode, ctrl_mode, preset, duration_s)
    rows = DropRows(op.rec.truth, op.rec.estimate, op.rec.command, op.rec.pressure['p1'],
                    op.rec.pressure['p2'])
    return trace_of(rows, label, mode, t0, duration_s, truth=True)


class Job:
    """One run of the job: the graph, the run folder and its manifest, stage by stage."""

    def __init__(self, op: Operator, graph: Graph, rig: Rig, args: argparse.Namespace,
                 run_dir: Path, manifest: RunManifest, rtf: float) -> None:
        self.op, self.graph, self.rig, self.args = op, graph, rig, args
        self.run_dir, self.manifest, self.rtf = run_dir, manifest, rtf
        self.model_file: str | None = None
        self.active: StageRecorder | None = None       # the recorder of the running stage

    def _recorder(self, stage: Stage) -> StageRecorder:
        n = len(self.manifest.stages)
        return StageRecorder(self.op, self.graph, self.run_dir / stage.bag,
                             TOPICS[self.rig.name], self.rig.sim_time,
                             f'his_experiment {__version__}, {self.rig.name} rig: stage '
                             f'{stage.name} ({stage.kind} {stage.mode} {stage.label})'.strip(),
                             f'mcap_recorder_{n:02d}')

    def recorded(self, stage: Stage, body: Callable[[StageRecorder], None],
                 nodes: Sequence[str] = ()) -> None:
        """Run ``body`` with a recorder for ``stage``; the manifest says how it ended."""
        self.manifest.save(self.run_dir)
        rec = self._recorder(stage)
        self.active = rec
        try:
            body(rec)
            rec.finish(self.op.rig_time_ns())
        except BaseException as exc:
            why = 'interrupted (Ctrl-C)' if isinstance(exc, KeyboardInterrupt) else \
                (str(exc).splitlines() or [type(exc).__name__])[0]
            stage.status = f'failed: {why}'
            self.manifest.save(self.run_dir)
            raise      # the recorder goes on until the rig is safe: close_recording()
        self.active = None
        stage.status = 'done'
        self.manifest.save(self.run_dir)

    def close_recording(self) -> None:
        """Stop the recorder of a stage that failed (after the rig is made safe, so the
        bag holds the stop too)."""
        rec, self.active = self.active, None
        if rec is not None:
            try:
                rec.stop()
            except StageError as exc:
                progress(f'  the stage\'s recorder: {exc}')

    def sweep(self, label: str, closed_loop: str | None) -> Path:
        """One sweep (open loop: ``closed_loop`` None), recorded; the node's result folder."""
        stage = self.manifest.new_stage('fvi', label, preset=closed_loop or '',
                                        controller='active' if closed_loop else 'passive')
        args = self.args
        folder: list[Path] = []

        def body(rec: StageRecorder) -> None:
            self.rig.at_rest_for_sweep(self.op, stage.name, closed_loop)
            rec.wait_ready(self.rig.nodes())
            # The sweep excites once the rig and the recorder hear its moment (2
            # subscribers), and its own start waits are long enough for a loaded machine.
            folder.append(run_fvi(self.op, label, self.run_dir / 'fvi', args, self.rtf, 1,
                                  4 if closed_loop else 2, params={
                                      **sim_executor(self.rig.sim_time),
                                      'use_sim_time': self.rig.sim_time, 'min_subscribers': 2,
                                      'start_timeout_s': 60.0, **self.rig.fvi_params()}))
            if self.rig.name == 'hardware':
                self.op.set_params('lqr_controller', {'mode': 'passive'})
        self.recorded(stage, body)
        model = (folder[0] / 'model.yaml').resolve()
        try:
            stage.model = str(model.relative_to(self.run_dir.resolve()))
        except ValueError:
            stage.model = str(model)
        self.manifest.save(self.run_dir)
        self._check_bag(stage, folder[0])
        return folder[0]

    def _check_bag(self, stage: Stage, folder: Path) -> None:
        """The sweep again from its bag: the same points as the node's (said, not judged:
        the report is made from the bag)."""
        try:
            again = sweep_from_bag(read_bag(self.run_dir / stage.bag))
        except (SweepBagError, HisControlError) as exc:
            progress(f'  WARNING: the sweep cannot be analysed from its bag: {exc}')
            return
        node = load_model(folder / 'model.yaml')
        fit = analyse_points(again.points, again.params).model
        if fit is None:
            progress(f'  WARNING: {stage.name}: the points from its bag give no model')
            return
        ours, theirs = np.r_[fit.tf.num, fit.tf.den], np.r_[node.tf.num, node.tf.den]
        diff = float(np.max(np.abs(ours - theirs) / np.maximum(np.abs(theirs), 1e-300))) \
            if ours.shape == theirs.shape else math.inf
        progress(f'  {stage.name}: the bag gives the node\'s {len(again.points)} point(s) and '
                 f'model again (largest relative difference of a coefficient {diff:.1e})')

    def open_loop(self) -> None:
        progress('open loop: identifying it (multisine, controller passive)')
        folder = self.sweep('open-loop', None)
        self.use_model(str((folder / 'model.yaml').resolve()))

    def use_model(self, model_file: str) -> None:
        """The estimator restarts on ``model_file``, the controller redesigns from it."""
        model = load_model(model_file)
        progress(f'  model {model.tf} ({model.output_unit} per {model.input_unit}): the '
                 'estimator restarts on it, the controller redesigns')
        est = next((p for p in self.graph.nodes if p.name == 'roll_estimator'), None)
        if est is not None:
            self.graph.stop_node(est)
            self.op.rec.estimate.clear()
            start_estimator(self.graph, self.rig.node_params(), model_file)
        elif self.rig.name == 'hardware':
            raise StageError('roll_estimator was not started by the job (--attach): restart '
                             f'it on {model_file} and run the drops with --run')
        self.op.set_params('lqr_controller', {'model_file': model_file})
        self.op.wait('a valid roll estimate on the model', self.op.estimate_valid, 60.0)
        self.model_file = model_file

    def drops(self, modes: Sequence[str]) -> None:
        runs = [r for r in RUNS if r[0] in self.args.runs]
        total = len(modes) * len(runs)
        n = 0
        for mode in modes:
            for label, ctrl_mode, preset in runs:
                n += 1
                progress(f'drops: {n}/{total}: {mode}, {label}')
                stage = self.manifest.new_stage('drop', label, mode=mode, preset=preset,
                                                controller=ctrl_mode,
                                                duration_s=self.args.duration)
                self.recorded(stage, partial(self._drop, label=label, mode=mode,
                                             ctrl_mode=ctrl_mode, preset=preset))

    def _drop(self, rec: StageRecorder, label: str, mode: str, ctrl_mode: str,
              preset: str) -> None:
        self.rig.drop(self.op, label, mode, ctrl_mode, preset, self.args.duration,
                      before_drop=lambda: rec.wait_ready(self.rig.nodes()))

    def closed_loop(self) -> None:
        for preset in ('moderate', 'aggressive'):
            progress(f'closed loop: identifying it, {preset} LQG')
            self.sweep(f'{preset} closed-loop', preset)
        self.op.set_params('lqr_controller', {'mode': 'passive'})


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='his_experiment', description=__doc__.split('\n')[0])
    parser.add_argument('--rig', choices=('sim', 'hardware'), default='sim',
                        help='sim: the simulated rig (default); hardware: the drivers, '
                        'operated by a person')
    parser.add_argument('--attach', action='store_true',
                        help='hardware: use the drivers, estimator and controller already '
                        'running (e.g. from a launch file) instead of starting them')
    parser.add_argument('--params-file', action='append', default=[], type=Path,
                        help='hardware: a node-keyed parameter file for every node the job '
                        'starts (device paths, calibrations); may be given again')
    parser.add_argument('--sim-time', action='store_true',
                        help='hardware: the nodes on /clock (simulated devices)')
    parser.add_argument('--yes', action='store_true',
                        help='hardware: do not ask before each stage that moves the rig')
    parser.add_argument('--drop-threshold-deg', type=float, default=0.5,
                        help='hardware: the drop is seen when the roll leaves its level by '
                        'this much (default 0.5)')
    parser.add_argument('--operator-timeout-s', type=float, default=600.0,
                        help='hardware: wall seconds the operator has for each step')
    parser.add_argument('--stages', default=','.join(STAGE_GROUPS),
                        help='stage groups to run, comma separated (default '
                        'open_loop,drops,closed_loop)')
    parser.add_argument('--run', type=Path, default=None,
                        help='add the stages to this earlier run folder (its rig)')
    parser.add_argument('--report-only', type=Path, default=None, metavar='RUN',
                        help='write the report of the run folder RUN again from its bags '
                        '(into --out, default RUN/rebuilt); nothing runs')
    parser.add_argument('--real-time', action='store_true',
                        help='sim: run the rig in real time (default: sim time, faster)')
    parser.add_argument('--speed', type=float, default=2.0,
                        help='sim: real-time factor of the simulated rig (default 2)')
    parser.add_argument('--duration', type=float, default=8.0,
                        help='rig seconds recorded after each drop (default 8)')
    parser.add_argument('--modes', default='step,release',
                        help='drop modes to run, comma separated (default step,release)')
    parser.add_argument('--runs', default=','.join(r[0] for r in RUNS),
                        help='drop runs of each mode, comma separated (default '
                        'passive,moderate,aggressive)')
    parser.add_argument('--fvi-lines', type=int, default=20,
                        help='multisine lines, log-spaced (default 20)')
    parser.add_argument('--fvi-fmin', type=float, default=0.1,
                        help='lowest identified frequency, Hz (default 0.1)')
    parser.add_argument('--fvi-periods', type=int, default=2,
                        help='multisine periods measured (default 2)')
    parser.add_argument('--fvi-settle', type=float, default=6.0,
                        help='rig seconds the sweep waits before measuring (default 6)')
    parser.add_argument('--no-fvi', action='store_true',
                        help='the drops only, on the configured model (= --stages drops)')
    parser.add_argument('--out', type=Path, default=None,
                        help='run folder, new or empty (default ./report, or the first '
                        'free ./report_N: a run is never overwritten)')
    parser.add_argument('--domain', type=int, default=None,
                        help='ROS_DOMAIN_ID for the graph (default: derived from the pid)')
    return parser


def _check(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[str]:
    """Refuse a bad command line (exit 2) before anything is created; the stage groups."""
    if not (args.duration > 0 and math.isfinite(args.duration)):
        parser.error('--duration must be a positive number of seconds')
    if not (0.1 <= args.speed <= 20):
        parser.error('--speed must be between 0.1 and 20')
    if not (2 <= args.fvi_lines <= 200 and 0.01 <= args.fvi_fmin <= 5.0 and
            1 <= args.fvi_periods <= 50 and 0.0 <= args.fvi_settle <= 600.0):
        parser.error('--fvi-lines 2..200, --fvi-fmin 0.01..5 Hz, --fvi-periods 1..50, '
                     '--fvi-settle 0..600 s')
    if not (0.05 <= args.drop_threshold_deg <= 10.0):
        parser.error('--drop-threshold-deg must be between 0.05 and 10')
    if not (1.0 <= args.operator_timeout_s <= 86400.0):
        parser.error('--operator-timeout-s must be between 1 and 86400')
    modes = [m.strip() for m in args.modes.split(',') if m.strip()]
    if not modes or any(m not in ('step', 'release') for m in modes):
        parser.error('--modes takes step and/or release')
    args.modes = modes
    labels = [r.strip() for r in args.runs.split(',') if r.strip()]
    known = [r[0] for r in RUNS]
    if not labels or any(r not in known for r in labels):
        parser.error(f'--runs takes {", ".join(known)}')
    args.runs = labels
    groups = [g.strip() for g in args.stages.split(',') if g.strip()]
    if args.no_fvi:
        groups = ['drops']
    if not groups or any(g not in STAGE_GROUPS for g in groups):
        parser.error(f'--stages takes {", ".join(STAGE_GROUPS)}')
    if args.rig == 'sim' and (args.attach or args.params_file or args.sim_time):
        parser.error('--attach, --params-file and --sim-time are for --rig hardware')
    if args.rig == 'hardware' and args.real_time:
        parser.error('--real-time is for --rig sim (the hardware rig runs in real time '
                     'unless --sim-time)')
    for f in args.params_file:
        if not f.is_file():
            parser.error(f'--params-file {f}: no such file')
    return groups


def report_only(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """``--report-only RUN``: the report again from the run folder's manifest and bags."""
    run = args.report_only
    try:
        load_manifest(run)
        out = plan_output_dir(args.out or run / 'rebuilt', default=args.out is None)
        path = build_report(run, out)
    except (RunFolderError, OutputDirError) as exc:
        parser.exit(2, f'his_experiment: {exc}\n')
    except HisControlError as exc:
        parser.exit(1, f'his_experiment: the report cannot be made: {exc}\n')
    print(path.read_text(), flush=True)
    progress(f'report written to {path} from the bags of {run}')
    return 0


def _run_folder(parser: argparse.ArgumentParser,
                args: argparse.Namespace) -> tuple[Path, RunManifest, Path]:
    """The run folder, its manifest and where the report goes (checked before anything
    runs: a refused command line creates nothing)."""
    if args.run is not None:
        try:
            manifest = load_manifest(args.run)
            report = plan_output_dir(args.run / 'report', default=True)
        except (RunFolderError, OutputDirError) as exc:
            parser.error(str(exc))
        if manifest.rig != args.rig:
            parser.error(f'--run {args.run} is a run on the {manifest.rig} rig, not {args.rig}')
        return args.run, manifest, report
    try:
        run_dir = make_output_dir(plan_output_dir(args.out or DEFAULT_OUT,
                                                  default=args.out is None))
    except OutputDirError as exc:
        parser.error(str(exc))
    now = datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%dT%H:%M:%SZ')
    shown = {k: (str(v) if isinstance(v, Path) else
                 [str(x) for x in v] if isinstance(v, list) else v)
             for k, v in vars(args).items()}
    manifest = RunManifest(args.rig, started_utc=now, args=shown)
    manifest.save(run_dir)
    return run_dir, manifest, run_dir


class _Joined:
    """The domain of a graph somebody else runs (and holds the claim of)."""

    def __init__(self, domain_id: int) -> None:
        self.domain_id = domain_id

    def release(self) -> None:
        pass


def _domain(parser: argparse.ArgumentParser, args: argparse.Namespace) -> Any:
    """The ROS domain of the run. ``--attach`` joins the running graph's: ``--domain``, else
    ``ROS_DOMAIN_ID``; a parent that holds the claim of ``--domain`` says so with
    ``HIS_CONTROL_DOMAIN_HELD`` (a test with its simulated devices on it). Otherwise a free
    id is claimed (``--domain`` if it is free)."""
    held = os.environ.get('HIS_CONTROL_DOMAIN_HELD')
    if args.domain is not None and held == str(args.domain):
        return _Joined(args.domain)
    if args.attach:
        if args.domain is not None:
            return _Joined(args.domain)
        try:
            return _Joined(int(os.environ.get('ROS_DOMAIN_ID', '0') or 0))
        except ValueError:
            parser.error('ROS_DOMAIN_ID is not a number: give --domain')
    claim = claim_domain(preferred=args.domain)
    if args.domain is not None and claim.domain_id != args.domain:
        claim.release()
        parser.error(f'--domain {args.domain} is in use by another his_control process')
    return claim


def _earlier_model(run_dir: Path, manifest: RunManifest) -> str | None:
    """The model of the newest open-loop sweep of an earlier pass, if any."""
    for s in reversed(manifest.stages):
        if s.kind == 'fvi' and s.label == 'open-loop' and s.status == 'done' and s.model:
            path = (run_dir / s.model).resolve()
            if path.is_file():
                return str(path)
    return None


def main(argv: list[str] | None = None) -> int:
    """Run the job; returns the process exit code. Ctrl-C is raised only at a safe point
    of a wait (:class:`his_control.orchestration.operator.Interrupt`)."""
    try:
        previous = signal.getsignal(signal.SIGINT)
        INTERRUPT.install()
    except ValueError:          # not the main thread: the caller handles signals
        return _main(argv)
    try:
        return _main(argv)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _main(argv: list[str] | None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    groups = _check(parser, args)
    if args.report_only is not None:
        return report_only(parser, args)
    run_dir, manifest, report_dir = _run_folder(parser, args)
    rtf = 1.0 if (args.real_time or (args.rig == 'hardware' and not args.sim_time)) else \
        args.speed
    rig: Rig = SimRig(args, rtf) if args.rig == 'sim' else HardwareRig(args)
    claim = _domain(parser, args)
    domain = claim.domain_id
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    op: Operator | None = None
    started = time.monotonic()
    logs = run_dir / 'logs'
    if args.run is not None:
        logs = plan_output_dir(run_dir / 'logs', default=True)
    try:
        with Graph(domain, logs) as graph:
            progress(f'the graph: {rig.name} rig (domain {domain}, '
                     f'{"real time" if rtf == 1.0 else f"sim time x{rtf:g}"}); run folder '
                     f'{run_dir}')
            rig.start(graph)
            op = Operator(ctx, graph, rig.name)
            job = Job(op, graph, rig, args, run_dir, manifest, rtf)
            try:
                rig.wait_up(op)
                if 'open_loop' in groups:
                    job.open_loop()
                elif args.run is not None and (model := _earlier_model(run_dir, manifest)):
                    job.use_model(model)
                if 'drops' in groups:
                    job.drops(args.modes)
                if 'closed_loop' in groups:
                    job.closed_loop()
            except BaseException as exc:
                what = 'interrupted' if isinstance(exc, KeyboardInterrupt) else \
                    f'FAILED: {exc}'
                progress(f'{what}; making the rig safe')
                try:
                    for line in rig.safe_stop(op):
                        progress(f'  {line}')
                except BaseException as again:  # noqa: BLE001 (a second Ctrl-C, a dead graph)
                    progress(f'  could not make the rig safe: {again}')
                job.close_recording()
                raise
        progress('report: from the stages\' bags')
        try:
            path = build_report(run_dir, report_dir)
        except RunFolderError as exc:
            progress(f'no report: {exc}')
            return 1
        print(path.read_text(), flush=True)
        progress(f'report written to {path} in {time.monotonic() - started:.0f} s')
        return 0
    except KeyboardInterrupt:
        progress('interrupted: every node the job started stopped')
        return 130
    except (StageError, RuntimeError, FileNotFoundError, HisControlError) as exc:
        progress(f'FAILED: {exc}')
        return 1
    finally:
        if op is not None:
            op.close()
        rclpy.try_shutdown(context=ctx)
        claim.release()


def entry() -> None:
    """Console-script entry point."""
    sys.exit(main())
