"""``his_experiment``: the main job on the simulated rig, through the real node graph.

Stage by stage (each one says what it waits for):
 1. start ``sim_rig`` as its own process (sim time, faster than real time by default);
 2. passive drop test, step mode: a sudden roll moment sized for the paper's 4.56 deg peak;
 3. passive drop test, release mode: let go from a held roll angle;
 4. print the results beside the paper's figures and write them to the report folder.

Later capabilities (estimator, controller, identification) join this job as they land.
Ctrl-C stops every child process; a failed stage exits non-zero with the reason.
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from his_control import __version__
from his_control.core.metrics import ResponseMetrics, response_metrics
from his_control.resources import config_path
from his_control.ros.graph import Graph, free_domain_id
from his_control.ros.msgs import STATE_QOS, stamp_to_ns

PAPER = {'step_peak_deg': 4.56, 'release_settling_s': 5.0}


class StageError(RuntimeError):
    """A stage of the job failed; the message says which and why."""


@dataclass
class DropRun:
    """One recorded drop test: time from the drop (s), roll (deg), and its metrics."""

    label: str
    t_s: np.ndarray
    roll_deg: np.ndarray
    metrics: ResponseMetrics


class Operator:
    """The job's own node: calls the rig's services and records its ground truth."""

    def __init__(self, ctx: Context) -> None:
        self.node = Node('his_experiment', context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.truth: list[tuple[int, float]] = []
        self.node.create_subscription(JointState, 'sim/truth', self._on_truth, STATE_QOS)
        self.drop = self.node.create_client(Trigger, 'sim_rig/drop_test')
        self.reset = self.node.create_client(Trigger, 'sim_rig/reset')
        self.params = AsyncParameterClient(self.node, 'sim_rig')

    def _on_truth(self, msg: JointState) -> None:
        self.truth.append((stamp_to_ns(msg.header.stamp), float(msg.position[0])))

    def wait(self, what: str, predicate: Callable[[], bool], timeout_s: float,
             graph: Graph) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise StageError(f'timed out after {timeout_s:.0f} s waiting for {what}')
            graph.check_alive()
            self.executor.spin_once(timeout_sec=0.05)

    def trigger(self, client: object, graph: Graph) -> str:
        future = client.call_async(Trigger.Request())  # type: ignore[attr-defined]
        self.wait(f'service {client.srv_name}', future.done, 10.0, graph)  # type: ignore
        res = future.result()
        if not res.success:
            raise StageError(f'{client.srv_name} refused: {res.message}')  # type: ignore
        return str(res.message)

    def set_param(self, name: str, value: object, graph: Graph) -> None:
        future = self.params.set_parameters([Parameter(name, value=value)])
        self.wait(f'parameter {name} on sim_rig', future.done, 10.0, graph)
        result = future.result().results[0]
        if not result.successful:
            raise StageError(f'sim_rig refused {name}={value!r}: {result.reason}')

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()


def _progress(msg: str) -> None:
    print(f'[his_experiment] {msg}', flush=True)


def run_drop(op: Operator, graph: Graph, mode: str, duration_s: float, rtf: float) -> DropRun:
    """Reset the rig, start a drop in ``mode``, record ``duration_s`` of sim time."""
    op.set_param('drop.mode', mode, graph)
    op.trigger(op.reset, graph)
    op.truth.clear()
    op.wait('ground truth from sim_rig', lambda: len(op.truth) > 5, 20.0, graph)
    msg = op.trigger(op.drop, graph)
    t0 = op.truth[-1][0]
    _progress(f'{msg}; recording {duration_s:.0f} s of rig time '
              f'(about {duration_s / rtf:.0f} s)')
    op.wait(f'{duration_s:.0f} s of rig time after the {mode} drop',
            lambda: op.truth[-1][0] - t0 >= duration_s * 1e9, duration_s / rtf * 3 + 30, graph)
    # t0 is the last sample before the drop, within one publish period of it.
    data = np.array([(t, r) for t, r in op.truth if t > t0])
    t_s = (data[:, 0] - t0) / 1e9
    roll = np.degrees(data[:, 1])
    metrics = response_metrics(t_s, roll, initial=0.0 if mode == 'step' else None,
                               final=0.0 if mode == 'release' else None)
    return DropRun(f'passive, {mode}', t_s, roll, metrics)


def write_report(out: Path, runs: list[DropRun]) -> Path:
    """CSV traces and a Markdown table of this run beside the paper's figures."""
    out.mkdir(parents=True, exist_ok=True)
    for run in runs:
        with open(out / f'drop_{run.label.replace(", ", "_")}.csv', 'w', newline='') as f:
            w = csv.writer(f)
            w.writerow(['t_s', 'roll_deg'])
            w.writerows(zip(run.t_s.round(6), run.roll_deg.round(6)))
    lines = [f'# his_control drop tests on the simulated rig (version {__version__})', '',
             '| run | peak roll (deg) | paper | 2 % settling (s) | paper | final (deg) |',
             '|---|---|---|---|---|---|']
    for run in runs:
        m = run.metrics
        settle = f'{m.settling_time_s:.2f}' if m.settling_time_s is not None else 'not settled'
        paper_peak = f'{PAPER["step_peak_deg"]:.2f}' if 'step' in run.label else '(start angle)'
        paper_settle = f'{PAPER["release_settling_s"]:.1f}'
        lines.append(f'| {run.label} | {m.peak:.3f} | {paper_peak} | {settle} | '
                     f'{paper_settle} | {m.final:.3f} |')
    lines += ['', 'Settling: the roll stays within 2 % of the event size (the larger of '
              '|initial - final| and the largest excursion) around the final value: for the '
              'step, 2 % of the final roll; for the release, 2 % of the initial angle.']
    path = out / 'README.md'
    path.write_text('\n'.join(lines) + '\n')
    return path


def main(argv: list[str] | None = None) -> int:
    """Run the job; returns the process exit code."""
    parser = argparse.ArgumentParser(prog='his_experiment', description=__doc__.split('\n')[0])
    parser.add_argument('--real-time', action='store_true',
                        help='run the rig in real time (default: sim time, faster)')
    parser.add_argument('--speed', type=float, default=5.0,
                        help='real-time factor of the simulated rig (default 5)')
    parser.add_argument('--duration', type=float, default=12.0,
                        help='rig seconds recorded after each drop (default 12)')
    parser.add_argument('--out', type=Path, default=Path('report'),
                        help='report folder (default ./report)')
    parser.add_argument('--domain', type=int, default=None,
                        help='ROS_DOMAIN_ID for the graph (default: derived from the pid)')
    args = parser.parse_args(argv)
    if args.duration <= 0 or not math.isfinite(args.duration):
        parser.error('--duration must be a positive number of seconds')
    if not (0.1 <= args.speed <= 100):
        parser.error('--speed must be between 0.1 and 100')
    rtf = 1.0 if args.real_time else args.speed
    domain = args.domain if args.domain is not None else free_domain_id()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    op = None
    try:
        with Graph(domain, args.out / 'logs') as graph:
            _progress(f'stage 1/4: starting sim_rig (domain {domain}, '
                      f'{"real time" if rtf == 1.0 else f"sim time x{rtf:g}"})')
            rig_params: dict[str, object] = {'publish_clock': rtf != 1.0,
                                             'real_time_factor': rtf}
            graph.start('sim_rig', params_files=[config_path('sim_rig.yaml')],
                        params=rig_params)
            op = Operator(ctx)
            op.wait('sim_rig services', lambda: op.drop.service_is_ready()
                    and op.params.services_are_ready(), 30.0, graph)
            _progress('stage 2/4: passive drop test, step of roll moment')
            runs = [run_drop(op, graph, 'step', args.duration, rtf)]
            _progress('stage 3/4: passive drop test, release from a held angle')
            runs.append(run_drop(op, graph, 'release', args.duration, rtf))
            _progress('stage 4/4: report')
            path = write_report(args.out, runs)
            print(path.read_text(), flush=True)
            _progress(f'report written to {path}')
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


def entry() -> None:
    """Console-script entry point."""
    sys.exit(main())


