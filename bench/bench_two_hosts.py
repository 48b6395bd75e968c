#!/usr/bin/env python3
"""Benchmark (not a test): the loop's latency with the recorder on another host, and the
completeness of the bag recorded across hosts (``doc/two_pcs.md``).

Two network namespaces of this machine joined by a veth pair stand for the rig PC and the
analysis PC (:class:`his_control.orchestration.hosts.HostPair`; needs root). The five-node
loop runs on the rig host (real time, 200 Hz, controller active, ``publish_command_source``)
with a probe (``host_probe``) where the rig hears the commands. Variants:

- ``no-recorder``: the loop and the probe only;
- ``recorder-same-host``: ``mcap_recorder`` on the rig host too;
- ``recorder-other-host``: the recorder and a monitor on the analysis host.

Discovery (``--discovery``): ``profile``, the shipped Fast DDS profile
(``config/fastdds/two_pcs.xml``: UDPv4 on the veth address only, no shared memory, also between
the rig's own processes), or ``static_peers`` (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` +
``ROS_STATIC_PEERS``: rmw_fastrtps's shared memory between processes of one host, UDP to the
other).

Per run, over ``--seconds`` after a warm-up: the latency from the LVDT sample's stamp to the
command that used it arriving at the rig host's probe (median, p99, max; commands against the
samples published), with the recorder elsewhere also to the analysis host's monitor; the bag
against the rig probe over the bag's span (the loop's reliable streams: messages, missing,
extra); bytes on the veth.

    .venv/bin/python bench/bench_two_hosts.py                     # both discoveries, 20 s
    .venv/bin/python bench/bench_two_hosts.py --discovery profile --seconds 60
    .venv/bin/python bench/bench_two_hosts.py --quick             # 3 s, two variants
"""
from __future__ import annotations

import argparse
import os
import re
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from his_control.domains import claim_domain
from his_control.orchestration.description import start_loop, start_node
from his_control.orchestration.graph import Graph
from his_control.orchestration.host_probe import read_status
from his_control.orchestration.hosts import (HostPair, bag_stamps, completeness,
                                             static_peers_env, unavailable)
from his_control.recording.bag_reader import read_bag

VARIANTS = ('no-recorder', 'recorder-same-host', 'recorder-other-host')
CHECKED = ('roll/estimate', 'actuator/speed_cmd', 'sim/truth', 'actuator/state')
RECORDED = (*CHECKED, 'lvdt/left/displacement', 'lvdt/right/displacement', 'roll/measured',
            '/diagnostics')
RATE_HZ = 200.0
START_S = 180.0


def probe_argv(out: Path, name: str, topics: tuple[str, ...], source: bool) -> list[str]:
    argv = [sys.executable, '-m', 'his_control.orchestration.host_probe', '--out', str(out),
            '--name', name, *(['--source'] if source else [])]
    for topic in topics:
        argv += ['--topic', f'{topic}=sensor_msgs/msg/JointState']
    return argv


def wait(what: str, predicate: Any, graphs: tuple[Graph, ...], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        for graph in graphs:
            graph.check_alive()
        if time.monotonic() > deadline:
            raise RuntimeError(f'timed out waiting for {what}')
        time.sleep(0.1)


def count(path: Path, topic: str) -> int:
    s = read_status(path) or {}
    return int((s.get('topics') or {}).get(topic, {}).get('count') or 0)


def recording(path: Path) -> bool:
    rec = (read_status(path) or {}).get('recorder') or {}
    return int(rec.get('topics', 0)) >= len(RECORDED) and int(rec.get('messages_written', 0)) > 0


def latency(sources: list[list[int]], rows: list[list[int]], t0: int, t1: int
            ) -> dict[str, float]:
    """Sample stamp -> receipt of the command that used it (µs), samples stamped in
    [t0, t1)."""
    rx = {stamp: at for stamp, at in rows}
    seen, lat = set(), []
    for cmd, sample in sources:
        if t0 <= sample < t1 and sample not in seen and cmd in rx:
            seen.add(sample)
            lat.append(rx[cmd] - sample)
    a = np.array(lat, dtype=float) / 1e3
    if a.size == 0:
        return {'n': 0.0}
    return {'n': float(a.size), 'median': float(np.median(a)),
            'p99': float(np.percentile(a, 99)), 'max': float(np.max(a))}


def run(variant: str, discovery: str, seconds: float, work: Path) -> dict[str, Any]:
    """One variant on fresh namespaces; its figures."""
    work.mkdir(parents=True)
    with claim_domain() as claim, HostPair(f'{os.getpid()}') as pair:
        if discovery == 'profile':
            rig_env, ana_env = pair.rig.env(work), pair.analysis.env(work)
        else:
            rig_env, ana_env = static_peers_env(pair.rig), static_peers_env(pair.analysis)
        rig = Graph(claim.domain_id, work / 'rig', env=rig_env, prefix=pair.rig.prefix)
        ana = Graph(claim.domain_id, work / 'ana', env=ana_env, prefix=pair.analysis.prefix)
        graphs = (rig, ana)
        rig_file, mon_file, bag_dir = work / 'rig.json', work / 'monitor.json', work / 'bag'
        try:
            probe = rig.start_command('rig_probe', probe_argv(rig_file, 'rig_probe', CHECKED,
                                                              True))
            start_loop(rig, params={'lqr_controller': {
                'autostart': True, 'mode': 'active', 'publish_command_source': True}})
            wait('the loop', lambda: count(rig_file, 'actuator/speed_cmd') > 0, graphs,
                 START_S)
            recorder = monitor = None
            if variant != 'no-recorder':
                host = rig if variant == 'recorder-same-host' else ana
                recorder = start_node(host, 'mcap_recorder', params={
                    'topics': ','.join(RECORDED), 'output': str(bag_dir)})
                status_file = rig_file
                if host is ana:
                    monitor = ana.start_command('monitor', probe_argv(
                        mon_file, 'monitor', ('roll/estimate', 'actuator/speed_cmd'), False))
                    status_file = mon_file
                wait('the recorder recording', lambda: recording(status_file), graphs,
                     START_S)
            # Warm-up: 2 s of commands from here on.
            n0 = count(rig_file, 'actuator/speed_cmd')
            wait('the warm-up', lambda: count(rig_file, 'actuator/speed_cmd') > n0 + 2 * RATE_HZ,
                 graphs, START_S)
            before = pair.rig.counters()[pair.rig.interface]
            t0 = time.time_ns()
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                for graph in graphs:
                    graph.check_alive()
                time.sleep(0.2)
            t1 = time.time_ns()
            veth = {k: v - before[k] for k, v in
                    pair.rig.counters()[pair.rig.interface].items()}
            if recorder is not None:
                (rig if variant == 'recorder-same-host' else ana).stop_node(recorder, 60.0)
            if monitor is not None:
                ana.stop_node(monitor, 60.0)
            rig.stop_node(probe, 60.0)
        finally:
            ana.stop()
            rig.stop()
    rows = read_status(rig_file)
    assert rows is not None and rows['final']
    out: dict[str, Any] = {
        'load': os.getloadavg()[0],
        'rig': latency(rows['sources'], rows['topics']['actuator/speed_cmd']['rows'], t0, t1),
        'expected': seconds * RATE_HZ, 'veth': veth}
    if variant == 'recorder-other-host':
        mon = read_status(mon_file)
        assert mon is not None and mon['final']
        out['analysis'] = latency(rows['sources'],
                                  mon['topics']['actuator/speed_cmd']['rows'], t0, t1)
    if variant != 'no-recorder':
        bag = read_bag(bag_dir)
        out['bag_ok'] = bag.ok
        closing = (work / ('rig' if variant == 'recorder-same-host' else 'ana') /
                   'mcap_recorder.log').read_text(errors='replace')
        found = re.findall(r'mcap_recorder: closed .*, (\d+) lost', closing)
        out['lost'] = found[-1] if found else '?'
        out['bag'] = {t: completeness(bag_stamps(bag, t),
                                      [r[0] for r in rows['topics'][t]['rows']])
                      for t in CHECKED}
    return out


def _lat(d: dict[str, float] | None) -> str:
    if not d or not d.get('n'):
        return '—'
    return f'{d["median"]:.0f} / {d["p99"]:.0f} / {d["max"]:.0f}'


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--seconds', type=float, default=20.0)
    parser.add_argument('--variants', default=','.join(VARIANTS))
    parser.add_argument('--discovery', default='profile,static_peers')
    parser.add_argument('--rounds', type=int, default=1,
                        help='repeat every run this many times, interleaved (a shared '
                        "machine's load drifts)")
    parser.add_argument('--quick', action='store_true',
                        help='3 s, the profile, no recorder and the recorder on the other host')
    opts = parser.parse_args()
    if opts.quick:
        opts.seconds, opts.discovery = 3.0, 'profile'
        opts.variants = 'no-recorder,recorder-other-host'
    reason = unavailable()
    if reason is not None:
        # Where namespaces cannot be made (not root, a container): say so, measure nothing.
        print(f'| skipped | {reason} |')
        return
    print(f'# the loop over two hosts (network namespaces + veth), {os.cpu_count()} cores, '
          f'{RATE_HZ:g} Hz, {opts.seconds:g} s per run\n')
    print('| discovery | variant | commands | sample -> command at the rig µs (median / p99 '
          '/ max) | ... at the analysis host µs | bag: reliable streams (messages, missing, '
          'extra) | rig veth tx MB | load (1 min) |')
    print('|---|---|---|---|---|---|---|---|')
    with tempfile.TemporaryDirectory(prefix='bench_two_hosts_') as tmp:
        runs = [(r, d, v) for r in range(opts.rounds)
                for d in opts.discovery.split(',') if d for v in opts.variants.split(',') if v]
        for r, discovery, variant in runs:
            f = run(variant, discovery, opts.seconds, Path(tmp) / f'{discovery}_{variant}_{r}')
            bag = '—'
            if 'bag' in f:
                bag = '; '.join(f'{t} {c["bag"]}, {c["missing"]}, {c["extra"]}'
                                for t, c in f['bag'].items())
                bag += '' if f['bag_ok'] else ' (bag damaged)'
                bag += f'; recorder: {f["lost"]} lost (sequence gaps, all topics)'
            print(f'| {discovery} | {variant} | {f["rig"].get("n", 0):.0f}/{f["expected"]:.0f} '
                  f'| {_lat(f["rig"])} | {_lat(f.get("analysis"))} | {bag} | '
                  f'{f["veth"]["tx_bytes"] / 1e6:.2f} | {f["load"]:.1f} |', flush=True)


if __name__ == '__main__':
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    main()
