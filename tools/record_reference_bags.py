#!/usr/bin/env python3
"""Regenerate the reference bags with the main job itself.

Runs ``his_experiment --stages drops`` on the simulated rig (the graph of the main job:
``sim_rig`` in lock step, ``lvdt_left``, ``lvdt_right``, ``roll_estimator``,
``lqr_controller``, each with its config file; the configured model, no identification),
whose drop stages are each recorded by ``mcap_recorder`` into the run folder's ``bags/``,
then copies the bags named in ``--bags`` into ``--out`` (default ``bags/reference/``):

    passive_step <- drop_step_passive     moderate_step   <- drop_step_moderate
    passive_release <- drop_release_passive  aggressive_step <- drop_step_aggressive

A bag is taken only when it reads whole and its recorder lost nothing (its closing line in the
run's log). A reference bag that exists is replaced only with ``--replace``, and then moved
aside first (``<out>/../reference_replaced_<UTC>/``): nothing recorded is lost.

    .venv/bin/python tools/record_reference_bags.py --replace
    .venv/bin/python tools/record_reference_bags.py --out /tmp/ref --bags passive_step
"""
from __future__ import annotations

import argparse
import datetime
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

from his_control.recording.bag_reader import read_bag

ROOT = Path(__file__).resolve().parent.parent
#: reference bag -> the main job's stage (kind_mode_label)
BAGS = {'passive_step': 'drop_step_passive', 'moderate_step': 'drop_step_moderate',
        'aggressive_step': 'drop_step_aggressive', 'passive_release': 'drop_release_passive'}


def _say(msg: str) -> None:
    print(f'[record_reference_bags] {msg}', flush=True)


def _lost(log: Path) -> int | None:
    """What the recorder said it lost when it closed its bag (None: it did not say)."""
    closing = [line for line in log.read_text().splitlines() if 'mcap_recorder: closed' in line]
    found = re.search(r'(\d+) lost', closing[-1]) if closing else None
    return int(found.group(1)) if found else None


def main(argv: list[str] | None = None) -> int:
    """Record the reference bags; the exit code says whether it worked."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--out', type=Path, default=ROOT / 'bags' / 'reference')
    parser.add_argument('--bags', default=','.join(BAGS),
                        help=f'which, comma separated (default {",".join(BAGS)})')
    parser.add_argument('--duration', type=float, default=8.0,
                        help='rig seconds after each drop (default 8)')
    parser.add_argument('--speed', type=float, default=2.0,
                        help='the rig at most this times real time (default 2)')
    parser.add_argument('--replace', action='store_true',
                        help='replace reference bags that exist (moved aside first)')
    args = parser.parse_args(argv)
    names = [b.strip() for b in args.bags.split(',') if b.strip()]
    unknown = [n for n in names if n not in BAGS]
    if not names or unknown:
        parser.error(f'--bags takes {", ".join(BAGS)}')
    taken = [n for n in names if (args.out / n).exists()]
    if taken and not args.replace:
        parser.error(f'{", ".join(taken)} exist in {args.out}: --replace to replace them')
    modes = sorted({BAGS[n].split('_')[1] for n in names}, reverse=True)
    runs = [r for r in ('passive', 'moderate', 'aggressive')
            if any(BAGS[n].endswith(r) for n in names)]
    exe = Path(sys.executable).parent / 'his_experiment'
    with tempfile.TemporaryDirectory(prefix='reference_bags_') as tmp:
        run = Path(tmp) / 'run'
        cmd = [str(exe), '--stages', 'drops', '--modes', ','.join(modes), '--runs',
               ','.join(runs), '--duration', str(args.duration), '--speed', str(args.speed),
               '--out', str(run)]
        _say(' '.join(cmd))
        if subprocess.run(cmd).returncode != 0:
            _say('the main job failed: no reference bag changed')
            return 1
        stages = {s['name']: s for s in yaml.safe_load((run / 'run.yaml').read_text())['stages']}
        found = {}
        for name in names:
            stage = stages[BAGS[name]]
            bag_dir = run / stage['bag']
            n = stage['bag'].split('/')[-1].split('_')[0]
            lost = _lost(run / 'logs' / f'mcap_recorder_{int(n):02d}.log')
            bag = read_bag(bag_dir)
            if not bag.ok or lost != 0:
                _say(f'{name}: the recording is not whole (damage {len(bag.damage)}, lost '
                     f'{lost}): no reference bag changed; run again on a quieter machine')
                return 1
            found[name] = (bag_dir, len(bag.messages), len(bag.topics))
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%dT%H%M%SZ')
        aside = args.out.parent / f'{args.out.name}_replaced_{stamp}'
        for name, (bag_dir, count, topics) in found.items():
            dst = args.out / name
            if dst.exists():
                aside.mkdir(parents=True, exist_ok=True)
                shutil.move(str(dst), str(aside / name))
                _say(f'{dst} moved to {aside / name}')
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copytree(bag_dir, dst)
            # The bag's files are named after its folder, as rosbag2 names them.
            for f in dst.glob('*.mcap'):
                f.rename(dst / f.name.replace(bag_dir.name, name, 1))
            meta = dst / 'metadata.yaml'
            meta.write_text(meta.read_text().replace(bag_dir.name, name))
            size = sum(f.stat().st_size for f in dst.iterdir())
            _say(f'{dst}: {count} messages on {topics} topics, {size / 1024:.0f} KiB')
    return 0


if __name__ == '__main__':
    sys.exit(main())
