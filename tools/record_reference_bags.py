#!/usr/bin/env python3
"""Regenerate the reference bags: drop tests of ``sim_rig`` with the whole chain running.

Each bag is recorded by the ``mcap_recorder`` node from the full graph of
:func:`his_control.orchestration.experiment.start_graph` (``sim_rig`` with ``publish_clock`` and
``lockstep``, ``real_time_factor`` 4 by default; ``lvdt_left``, ``lvdt_right``,
``roll_estimator``, ``lqr_controller``), every node its own process on a claimed domain. In
lockstep the rig waits for each sample's command, so a run is deterministic up to noise and
goes at about real-time speed. Per bag: set the controller's mode and preset (an active step
engages before the drop, an active release at the release), reset the rig, start the recorder
(``use_sim_time``: log times are rig times), wait until it lists every topic, 1.5 s of rest,
``/sim_rig/drop_test`` (a release is held by the crane for ``drop.hold_s`` first), then
``--duration`` seconds of rig time after the drop instant (the ``drop`` flag of
``sim/truth``), then SIGINT to every node (the recorder closes the bag). A bag in which the
recorder counted lost messages is recorded again.

    .venv/bin/python tools/record_reference_bags.py            # into bags/reference/
    .venv/bin/python tools/record_reference_bags.py --out /tmp/ref --bags passive_step
"""
from __future__ import annotations

import argparse
import re
import shutil
import sys
import tempfile
from pathlib import Path

import rclpy
import yaml
from rclpy.context import Context
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from his_control.recording.bag_reader import Bag, read_bag
from his_control.orchestration.experiment import start_graph
from his_control.orchestration.graph import Graph, free_domain_id
from his_control.ros.msgs import stamp_to_ns
from his_control.orchestration.operator import GraphOperator, StageError
from his_control.core.units import NS

ROOT = Path(__file__).resolve().parent.parent
#: What a drop report, a replay into lvdt_driver and an offline replay of the chain
#: (``his_drop_report --replay-chain``) need; /clock is made again by bag_player.
TOPICS = ['sim/truth', 'actuator/state', 'his/pressure/p1', 'his/pressure/p2',
          'lvdt/left/raw', 'lvdt/right/raw', '/diagnostics', 'lvdt/left/displacement',
          'lvdt/right/displacement', 'roll/measured', 'roll/estimate', 'actuator/speed_cmd']
#: bag name -> (drop mode, controller mode, design preset)
BAGS = {'passive_step': ('step', 'passive', 'moderate'),
        'moderate_step': ('step', 'active', 'moderate'),
        'aggressive_step': ('step', 'active', 'aggressive'),
        'passive_release': ('release', 'passive', 'moderate')}
DEFAULT_BAGS = ('passive_step', 'moderate_step', 'aggressive_step')


class Operator(GraphOperator):
    """This tool's node: drives the graph (GraphOperator), follows the rig's time and drop."""

    def __init__(self, ctx: Context, graph: Graph) -> None:
        super().__init__(ctx, graph, 'reference_operator')
        self.t_ns = 0
        self.drop_ns: int | None = None
        self.node.create_subscription(JointState, 'sim/truth', self._on_truth, QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE))

    def _on_truth(self, msg: JointState) -> None:
        self.t_ns = stamp_to_ns(msg.header.stamp)
        names = list(msg.name)
        if self.drop_ns is None and 'drop' in names and msg.position[names.index('drop')] > 0.5:
            self.drop_ns = self.t_ns

    def set_param(self, name: str, value: object, node: str = 'sim_rig') -> None:
        """Set one parameter of ``node``; StageError if refused."""
        self.set_params(node, {name: value})


def _say(msg: str) -> None:
    print(f'[record_reference_bags] {msg}', flush=True)


def _shown(path: Path) -> str:
    """``path`` relative to the working folder when inside it (the bag stores it)."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _metadata(bag: Path) -> dict[str, object]:
    try:
        doc = yaml.safe_load((bag / 'metadata.yaml').read_text())
        return dict(doc['rosbag2_bagfile_information'])
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return {}


def _recording_all(bag: Path, topics: list[str]) -> bool:
    """True once the recorder lists every topic in the bag (it does when it subscribes)."""
    entries = _metadata(bag).get('topics_with_message_count') or []
    names = {e['topic_metadata']['name'] for e in entries}  # type: ignore[union-attr]
    return all('/' + t.lstrip('/') in names for t in topics)


def _has_rig_params(bag: Path) -> bool:
    custom = _metadata(bag).get('custom_data') or {}
    return '/sim_rig' in str(custom.get('his_control.node_parameters', ''))  # type: ignore


def _check(out: Path, recorder_log: Path) -> Bag:
    """The recorded bag, once the recorder has closed it, lost nothing and it reads whole."""
    closing = [line for line in recorder_log.read_text().splitlines()
               if line.startswith('mcap_recorder: closed')]
    _say(closing[-1] if closing else 'the recorder did not report closing the bag')
    lost = re.search(r'(\d+) lost$', closing[-1]) if closing else None
    if lost is None or int(lost.group(1)) > 0:
        raise StageError(f'{out}: the recorder lost messages (a busy machine?): '
                         f'{closing[-1] if closing else "no closing report"}')
    bag = read_bag(out)
    if not bag.ok:
        raise StageError(f'{out}: the bag did not close cleanly: '
                         f'{"; ".join(str(d) for d in bag.damage)}')
    return bag


def record(mode: str, out: Path, rtf: float, duration_s: float, domain: int,
           log_dir: Path, ctrl_mode: str = 'passive', preset: str = 'moderate') -> Path:
    """Record one drop test of ``mode`` (controller ``ctrl_mode``, ``preset``) into ``out``."""
    previous = out.with_name(out.name + '.previous')
    if previous.exists():
        shutil.rmtree(previous)
    previous.parent.mkdir(parents=True, exist_ok=True)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    op = None
    try:
        with Graph(domain, log_dir / out.name) as graph:
            start_graph(graph, rtf)
            op = Operator(ctx, graph)
            op.wait('sim_rig and lqr_controller services', op.ready, 60.0)
            op.set_param('mode', 'passive', 'lqr_controller')
            op.set_param('design.preset', preset, 'lqr_controller')
            op.set_param('drop.mode', mode)
            op.trigger(op.reset)
            if mode == 'step' and ctrl_mode == 'active':
                op.set_param('mode', 'active', 'lqr_controller')
            what = 'passive' if ctrl_mode == 'passive' else f'active ({preset} LQR)'
            description = (f'Reference bag: {what} {mode} drop test of the simulated rig '
                           f'with the whole chain (sim_rig in lockstep, real_time_factor '
                           f'{rtf:g}, lvdt_left, lvdt_right, roll_estimator, lqr_controller; '
                           f'{duration_s:g} s of rig time after the drop), recorded by '
                           'tools/record_reference_bags.py.')
            # The recorder writes into the final folder name; the previous bag waits
            # aside until the new one is complete.
            if out.exists():
                shutil.move(str(out), str(previous))
            recorder = graph.start('mcap_recorder', params={
                'topics': ','.join(TOPICS),
                'output': _shown(out.parent / out.name),
                'use_sim_time': True, 'description': description,
                'discovery_period_s': 0.2, 'chunk_interval_s': 0.5,
                'parameter_timeout_s': 10.0, 'qos_depth': 5000})
            op.wait('the recorder to subscribe', lambda: _recording_all(out, TOPICS), 30.0)
            # Rest before the drop: the recorder has subscribed, its matches take a moment.
            start = op.t_ns
            op.wait('1.5 s of rest', lambda: op.t_ns - start >= 3 * NS // 2, 20.0)
            _say(f'{mode}: {op.trigger(op.drop)}')
            op.wait('the drop', lambda: op.drop_ns is not None, 30.0)
            if mode == 'release' and ctrl_mode == 'active':
                op.set_param('mode', 'active', 'lqr_controller')
            drop_ns = op.drop_ns or 0
            # A margin: the recorder may lag the rig by a few tens of ms (wall) at SIGINT.
            op.wait(f'{duration_s:g} s after the drop',
                    lambda: op.t_ns - drop_ns >= (duration_s + 0.3) * NS,
                    duration_s * 3 + 30)
            # The recorder fetches the nodes' parameters as it discovers them, meanwhile:
            # they must be in the bag (metadata.yaml is rewritten when they arrive).
            op.wait('sim_rig parameters in the bag', lambda: _has_rig_params(out), 15.0)
        bag = _check(out, recorder.log_path)
    except BaseException:
        if previous.exists():                # keep the previous bag when this one failed
            shutil.rmtree(out, ignore_errors=True)
            shutil.move(str(previous), str(out))
        raise
    finally:
        if op is not None:
            op.close()
        rclpy.try_shutdown(context=ctx)
    shutil.rmtree(previous, ignore_errors=True)
    size = sum(f.stat().st_size for f in out.iterdir())
    _say(f'{out}: {len(bag.messages)} messages on {len(bag.topics)} topics, '
         f'{size / 1024:.0f} KiB')
    return out


def main(argv: list[str] | None = None) -> int:
    """Record the reference bags; the exit code says whether it worked."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--out', type=Path, default=ROOT / 'bags' / 'reference',
                        help='folder for the bag folders (default bags/reference/)')
    parser.add_argument('--bags', default=','.join(DEFAULT_BAGS),
                        help=f'bags to record, comma separated, of {", ".join(BAGS)} '
                        f'(default {",".join(DEFAULT_BAGS)})')
    parser.add_argument('--speed', type=float, default=4.0,
                        help='real-time factor of sim_rig (4; in lockstep the rig waits for '
                        'each command, so it runs at about real-time speed anyway)')
    parser.add_argument('--duration', type=float, default=6.5,
                        help='rig seconds recorded after each drop (6.5: a bag under 1 MB)')
    parser.add_argument('--attempts', type=int, default=3,
                        help='tries per bag: a bag with lost messages is recorded again (3)')
    args = parser.parse_args(argv)
    names = [n.strip() for n in args.bags.split(',') if n.strip()]
    unknown = [n for n in names if n not in BAGS]
    if unknown or not names:
        parser.error(f'--bags takes {", ".join(BAGS)}; not {", ".join(unknown) or "nothing"}')
    domain = free_domain_id()
    with tempfile.TemporaryDirectory(prefix='refbags_') as logs:
        for name in names:
            mode, ctrl_mode, preset = BAGS[name]
            for attempt in range(1, args.attempts + 1):
                try:
                    record(mode, args.out / name, args.speed, args.duration, domain,
                           Path(logs), ctrl_mode, preset)
                    break
                except (StageError, RuntimeError) as exc:
                    _say(f'attempt {attempt} of {args.attempts} failed: {exc}')
            else:
                _say(f'FAILED: no complete {name} bag; try a lower --speed')
                return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
