#!/usr/bin/env python3
"""Benchmark (not a test): recorder throughput and loss, and offline report speed.

For each total rate (messages per second, spread over ``--topics`` topics of JointState, a
reliable publisher each) a fresh ``mcap_recorder`` process records ``--seconds`` of
publishing from this process; the bag is then read back. Printed per rate: messages
published, recorded, lost, the recorder's own loss count (sequence gaps), its CPU use and the
bag's size. Then the offline side: ``read_bag`` and the drop report on the reference bags, in
messages per second.

    .venv/bin/python bench/bench_recorder.py --quick        # a few seconds
    .venv/bin/python bench/bench_recorder.py                # 500..5000 msg/s, 5 s each
    .venv/bin/python bench/bench_recorder.py --soak         # 1 kHz for a minute
"""
from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from his_control.analysis.drop_report import analyse
from his_control.recording.bag_reader import read_bag
from his_control.orchestration.graph import Graph, free_domain_id

sys.path.insert(0, str(Path(__file__).resolve().parent))
from procstat import cpu_seconds  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / 'bags' / 'reference'
QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                 reliability=ReliabilityPolicy.RELIABLE)


def record_at(rate: float, seconds: float, n_topics: int, work: Path,
              domain: int) -> dict[str, float]:
    """Publish ``rate`` msg/s in total for ``seconds`` into a recorder process; the figures."""
    out = work / f'bag_{int(rate)}'
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('bench_source', context=ctx)
    topics = [f'bench/t{i}' for i in range(n_topics)]
    pubs = [node.create_publisher(JointState, t, QOS) for t in topics]
    try:
        with Graph(domain, work / f'logs_{int(rate)}') as graph:
            rec = graph.start('mcap_recorder', params={
                'topic_regex': '/bench/t[0-9]+', 'output': str(out),
                'discovery_period_s': 0.1})
            deadline = time.monotonic() + 30.0
            while any(p.get_subscription_count() < 1 for p in pubs):
                if time.monotonic() > deadline:
                    raise RuntimeError('the recorder did not subscribe')
                graph.check_alive()
                time.sleep(0.02)
            time.sleep(0.3)
            cpu0 = cpu_seconds(rec.popen.pid)
            msg = JointState(name=['roll', 'his_piston'], position=[0.0, 0.0],
                             velocity=[0.0, 0.0], effort=[0.0, 0.0])
            per_tick = max(1, round(rate / 1000.0))        # batches at up to 1 kHz
            tick_s = per_tick / rate
            n = int(rate * seconds)
            start = time.monotonic()
            k = 0
            while k < n:
                target = start + (k / per_tick) * tick_s
                while time.monotonic() < target:
                    time.sleep(0.0001)
                for _ in range(min(per_tick, n - k)):
                    msg.position[0] = float(k)
                    pubs[k % n_topics].publish(msg)
                    k += 1
            pub_s = time.monotonic() - start
            time.sleep(1.0)
            cpu1 = cpu_seconds(rec.popen.pid)
        log = rec.log_path.read_text()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    bag = read_bag(out)
    lost = re.findall(r'(\d+) lost$', log, re.MULTILINE)
    size = sum(f.stat().st_size for f in out.iterdir())
    return {'rate': rate, 'achieved': n / pub_s, 'published': n, 'recorded': len(bag.messages),
            'gaps': float(lost[-1]) if lost else float('nan'),
            'cpu': (cpu1 - cpu0) / (pub_s + 1.0), 'kib': size / 1024, 'ok': float(bag.ok)}


def offline_speed(repeat: int) -> list[tuple[str, int, float, float]]:
    """(bag, messages, read msg/s, read + report msg/s) for each reference bag."""
    rows = []
    for bag_dir in sorted(REFERENCE.iterdir()):
        t0 = time.perf_counter()
        for _ in range(repeat):
            bag = read_bag(bag_dir)
        t1 = time.perf_counter()
        for _ in range(repeat):
            analyse(read_bag(bag_dir))
        t2 = time.perf_counter()
        n = len(bag.messages)
        rows.append((bag_dir.name, n, n * repeat / (t1 - t0), n * repeat / (t2 - t1)))
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true', help='two rates, 1 s each')
    parser.add_argument('--soak', action='store_true', help='1000 msg/s for 60 s')
    parser.add_argument('--rates', type=float, nargs='+', default=[500, 1000, 2000, 5000])
    parser.add_argument('--seconds', type=float, default=5.0)
    parser.add_argument('--topics', type=int, default=3)
    args = parser.parse_args(argv)
    rates, seconds = args.rates, args.seconds
    if args.quick:
        rates, seconds = [500.0, 2000.0], 1.0
    if args.soak:
        rates, seconds = [1000.0], 60.0
    domain = free_domain_id()
    print(f'recorder: {args.topics} topics (JointState, reliable), {seconds:g} s per rate, '
          f'one recorder process per rate, {os.cpu_count()} cores')
    print('| rate (msg/s) | achieved | published | recorded | lost | recorder gaps | '
          'recorder CPU | bag (KiB) |')
    print('|---|---|---|---|---|---|---|---|')
    worst = 0
    with tempfile.TemporaryDirectory(prefix='bench_recorder_') as work:
        for rate in rates:
            r = record_at(rate, seconds, args.topics, Path(work), domain)
            lost = int(r['published'] - r['recorded'])
            worst = max(worst, lost)
            print(f'| {r["rate"]:.0f} | {r["achieved"]:.0f} | {r["published"]:.0f} | '
                  f'{r["recorded"]:.0f} | {lost} | {r["gaps"]:.0f} | '
                  f'{100 * r["cpu"]:.0f} % | {r["kib"]:.0f} |', flush=True)
    print()
    print('offline: read_bag and the drop report on the reference bags')
    print('| bag | messages | read (msg/s) | read + report (msg/s) |')
    print('|---|---|---|---|')
    for name, n, read_rate, report_rate in offline_speed(1 if args.quick else 3):
        print(f'| {name} | {n} | {read_rate:.0f} | {report_rate:.0f} |')
    return 0 if worst == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
