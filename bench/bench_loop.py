#!/usr/bin/env python3
"""Benchmark (not a test): closed-loop latency through the ROS graph, against bare rclpy.

The loop is rig -> two LVDT drivers -> estimator -> controller -> rig, each a process. The
latency of one cycle runs from the LVDT sample's stamp (the rig's sample time) to the motor
speed command that used it arriving at a subscriber in another process (this script's probe,
where the rig would receive it); the controller says which sample each command used on
``actuator/speed_cmd/source`` (``publish_command_source``). Per rate and variant, over a
window of ``--seconds``: median, p99 and maximum latency, the latency at issue (in the
controller), cycles without a command (missed), commands later than one period, the rig's
overruns and the CPU use of each process (% of one core).

Variants:

- ``baseline``: ``bench/pingpong.py``, five bare rclpy processes relaying the same message
  types over the same hops with QoS as the suite's, spun by ``rclpy``'s default
  ``SingleThreadedExecutor``; ``baseline-events`` the same on the events executor;
- ``before``: the suite as of ``--before`` (a git commit, run from a temporary worktree);
- ``after-single``: the current suite on the single-threaded executor;
- ``after``: the current suite, default configuration (separate processes);
- ``composed``: the current suite's loop in one process (``control_loop``), one executor;
- ``hardware``: the loop through the hardware drivers on simulated devices: ``sim_rig`` in
  devices mode (an IIO folder, a simulated CiA 402 drive on a CAN hub on 127.0.0.1), the
  LVDT drivers on the IIO backend (the sample's stamp is their read), ``motor_drive`` on
  the CAN bus with the rig PC's settings. Besides the latency to the probe it gives the
  latency to the drive: a sniffer on the CAN hub (a third socketcand client, like
  ``candump``) stamps each RPDO, matched to its command by the target velocity it carries.

    .venv/bin/python bench/bench_loop.py --quick                # 200 Hz, 3 s, a few variants
    .venv/bin/python bench/bench_loop.py                        # 200/500/1000 Hz, 60 s each
    .venv/bin/python bench/bench_loop.py --rates 1000 --variants baseline,after --seconds 20
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, TimeReference

from his_control.orchestration.description import LOOP as SUITE
from his_control.orchestration.description import (HARDWARE_LOOP, NODES, driver_params,
                                                   free_tcp_port, rig_devices)
from his_control.orchestration.graph import Graph, NodeProcess, free_domain_id
from his_control.ros.msgs import stamp_to_ns
from his_control.ros.runner import make_executor

sys.path.insert(0, str(Path(__file__).resolve().parent))
from procstat import cpu_seconds  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PINGPONG = Path(__file__).resolve().parent / 'pingpong.py'
#: The commit before the loop work (the trace topic and executor parameter, old hot paths).
BEFORE_REF = 'd33336d3f5615d19cb1999f2576ef44c4be1d1e7'
VARIANTS = ('baseline', 'baseline-events', 'before', 'after-single', 'after', 'composed',
            'hardware')
#: The simulated drive (node 1): its RPDO1 COB-ID and velocity units (counts/s at 4096
#: counts per revolution: config/motor_drive.yaml, config/sim_rig.yaml devices).
RPDO1 = 0x201
#: The warm-up fails when no new traced command comes for this long (s).
STALL_S = 90.0
UNITS_PER_RAD_S = 4096.0 / (2.0 * np.pi)
#: The CAN hub port of each hardware graph (its rig chose it).
_CAN_PORT: dict[int, int] = {}
PROBE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                       reliability=ReliabilityPolicy.RELIABLE)


@dataclass
class Probe:
    """Receipt times of commands, their source stamps and the rig's diagnostics."""

    rx: list[tuple[int, int]] = field(default_factory=list)        # (cmd stamp, rx ns)
    source: list[tuple[int, int]] = field(default_factory=list)    # (cmd stamp, sample ns)
    rig: dict[str, str] = field(default_factory=dict)
    value: dict[int, float] = field(default_factory=dict)          # cmd stamp -> rad/s
    rpdo: list[tuple[int, int]] = field(default_factory=list)      # (bus ns, target units)
    sniffing: bool = False

    def on_cmd(self, msg: JointState) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        self.rx.append((stamp, time.time_ns()))
        if msg.velocity:
            self.value[stamp] = float(msg.velocity[0])

    def on_frame(self, frame: object) -> None:
        """A CAN frame heard on the hub: an RPDO1 (controlword, target velocity) of the
        drive, stamped at receipt (the sniffer's reading thread)."""
        data = bytes(getattr(frame, 'data', b''))
        if getattr(frame, 'arbitration_id', 0) == RPDO1 and len(data) >= 6:
            self.rpdo.append((time.time_ns(), int.from_bytes(data[2:6], 'little',
                                                             signed=True)))

    def on_source(self, msg: TimeReference) -> None:
        self.source.append((stamp_to_ns(msg.header.stamp), stamp_to_ns(msg.time_ref)))

    def on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == 'sim_rig: rig':
                self.rig = {kv.key: kv.value for kv in status.values}


def overrides(rate: float, executor: str | None) -> dict[str, object]:
    """The node-keyed parameter file of one run: the loop at ``rate``, active, traced."""
    common = {} if executor is None else {'executor': executor}
    return {
        'sim_rig': {'ros__parameters': {**common, 'publish_rate_hz': rate,
                                        'physics_rate_hz': 1000.0 if rate <= 1000 else rate}},
        **{f'lvdt_{s}': {'ros__parameters': {**common, 'sample_rate_hz': rate}}
           for s in ('left', 'right')},
        # left and right share each stamp: pair within a quarter period, never a neighbour
        'roll_estimator': {'ros__parameters': {**common,
                                               'pair_tolerance_s': min(1e-3, 0.25 / rate)}},
        'lqr_controller': {'ros__parameters': {**common, 'autostart': True, 'mode': 'active',
                                               'publish_command_source': True}},
    }


def worktree(ref: str, work: Path) -> Path:
    """A checkout of ``ref`` under ``work`` (git worktree, detached)."""
    path = work / f'before_{ref[:10]}'
    if not path.exists():
        subprocess.run(['git', '-C', str(ROOT), 'worktree', 'add', '--detach', '--force',
                        str(path), ref], check=True, capture_output=True)
    return path


def start_variant(variant: str, rate: float, graph: Graph, work: Path,
                  before_ref: str) -> dict[str, int]:
    """Start the processes of ``variant``; {name: pid}."""
    if variant.startswith('baseline'):
        executor = 'events' if variant == 'baseline-events' else 'single'
        pids = {}
        for role in ('ctrl', 'join', 'left', 'right', 'source'):
            log_path = graph.log_dir / f'pingpong_{role}.log'
            log = open(log_path, 'wb')  # noqa: SIM115 (closed by graph.stop())
            popen = subprocess.Popen(
                [sys.executable, str(PINGPONG), role, '--rate', str(rate),
                 '--executor', executor], stdout=log, stderr=subprocess.STDOUT,
                env=graph.env, start_new_session=True)
            graph.nodes.append(NodeProcess(role, popen, log_path, log))
            pids[role] = popen.pid
        return pids
    executor = 'single' if variant == 'after-single' else None
    params = work / f'params_{variant}_{int(rate)}.yaml'
    params.write_text(yaml.safe_dump(overrides(rate, executor)))
    if variant == 'before':
        tree = worktree(before_ref, work)
        graph.env['PYTHONPATH'] = str(tree)
        graph.env['HIS_CONTROL_SHARE'] = str(tree)
    if variant == 'composed':
        proc = graph.start('control_loop', params_files=[params])
        return {'control_loop': proc.popen.pid}
    if variant == 'hardware':
        return start_hardware(rate, graph, work, params)
    pids = {}
    for name in SUITE:
        exe, cfg = NODES[name].executable, str(NODES[name].config)
        proc = graph.start(exe, name=name if exe != name else None,
                           params_files=[_config(variant, work, before_ref, cfg), params])
        pids[name] = proc.popen.pid
    return pids


def start_hardware(rate: float, graph: Graph, work: Path, params: Path) -> dict[str, int]:
    """The hardware variant's processes: the rig in devices mode first (its IIO folder and
    CAN hub must be there when the drivers open them), then the drivers and the loop."""
    port = free_tcp_port()
    iio = work / f'iio_{int(rate)}'
    pids = {}
    rig = NODES['sim_rig']
    proc = graph.start(rig.executable, params_files=[str(rig.config_file()), params],
                       params=rig_devices(iio, port))
    pids['sim_rig'] = proc.popen.pid
    _CAN_PORT[id(graph)] = port
    deadline = time.monotonic() + 60.0
    while not ((iio / 'iio:device0' / 'in_voltage1_raw').exists() and _listening(port)):
        if time.monotonic() > deadline:
            raise RuntimeError('sim_rig did not bring up its devices')
        _check(graph)
        time.sleep(0.1)
    drivers = driver_params(iio / 'iio:device0', port)
    for name in HARDWARE_LOOP[1:]:
        spec = NODES[name]
        proc = graph.start(spec.executable, name=name if spec.executable != name else None,
                           params_files=[str(spec.config_file()), params],
                           params={**spec.params, **drivers.get(name, {})})
        pids[name] = proc.popen.pid
    return pids


def _listening(port: int) -> bool:
    import socket
    with socket.socket() as sock:
        sock.settimeout(0.5)
        return sock.connect_ex(('127.0.0.1', port)) == 0


def _config(variant: str, work: Path, before_ref: str, name: str) -> Path:
    base = worktree(before_ref, work) if variant == 'before' else ROOT
    return base / 'config' / name


def measure(variant: str, rate: float, seconds: float, work: Path,
            before_ref: str) -> dict[str, object]:
    """Run one variant at one rate; its figures."""
    domain = free_domain_id()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('loop_probe', context=ctx)
    probe = Probe()
    node.create_subscription(JointState, 'actuator/speed_cmd', probe.on_cmd, PROBE_QOS)
    node.create_subscription(TimeReference, 'actuator/speed_cmd/source', probe.on_source,
                             PROBE_QOS)
    node.create_subscription(DiagnosticArray, '/diagnostics', probe.on_diag, PROBE_QOS)
    executor = make_executor('events', ctx)
    executor.add_node(node)

    def spin_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))
    sniffer = None
    try:
        with Graph(domain, work / f'logs_{variant}_{int(rate)}') as graph:
            pids = start_variant(variant, rate, graph, work, before_ref)
            if variant == 'hardware':
                sniffer = _sniff(_CAN_PORT[id(graph)], probe)
                probe.sniffing = True
            # Warm-up: two seconds' worth of traced commands. A graph on a loaded machine
            # may take long to get there; it fails only when no new traced command comes
            # for STALL_S (a start-up or a loop that stands still).
            seen, stall_end = 0, time.monotonic() + STALL_S
            while len(probe.source) < rate * 2:
                if len(probe.source) > seen:
                    seen, stall_end = len(probe.source), time.monotonic() + STALL_S
                if time.monotonic() > stall_end:
                    raise RuntimeError(f'{variant} at {rate:g} Hz: no new traced command for '
                                       f'{STALL_S:g} s ({seen} so far)')
                _check(graph)
                spin_for(0.1)
            spin_for(1.0)
            cpu0 = {k: cpu_seconds(p) for k, p in pids.items()}
            t0 = time.time_ns()
            overruns0 = int(probe.rig.get('overruns', 0))
            spin_for(seconds)
            t1 = time.time_ns()
            cpu1 = {k: cpu_seconds(p) for k, p in pids.items()}
            _check(graph)
            overruns = int(probe.rig.get('overruns', 0)) - overruns0
            spin_for(0.5)                              # the last commands arrive
    finally:
        if sniffer is not None:
            notifier, bus = sniffer
            notifier.stop()
            bus.shutdown()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return figures(probe, t0, t1, rate, {k: (cpu1[k] - cpu0[k]) / (seconds) for k in pids},
                   overruns)


def _sniff(port: int, probe: Probe) -> tuple[object, object]:
    """A socketcand client on the hub that hands every frame to the probe."""
    import can

    from his_control.io.canopen_drive import quiet_socketcand_client
    quiet_socketcand_client()
    bus = can.Bus(interface='socketcand', host='127.0.0.1', port=port, channel='can0')
    return can.Notifier(bus, [probe.on_frame], timeout=0.05), bus


def _check(graph: Graph) -> None:
    for proc in graph.nodes:
        if not proc.alive():
            raise RuntimeError(f'{proc.name} exited ({proc.popen.returncode}):\n'
                               f'{proc.log_tail()}')


def figures(probe: Probe, t0: int, t1: int, rate: float, cpu: dict[str, float],
            overruns: int) -> dict[str, object]:
    """Latency statistics of the samples stamped in [t0, t1)."""
    rx = dict(probe.rx)
    issued, delivered, samples = [], [], set()
    for cmd_ns, sample_ns in probe.source:
        if not t0 <= sample_ns < t1 or sample_ns in samples:
            continue
        samples.add(sample_ns)
        issued.append(cmd_ns - sample_ns)
        if cmd_ns in rx:
            delivered.append(rx[cmd_ns] - sample_ns)
    expected = int(round((t1 - t0) / 1e9 * rate))
    drive = _at_drive(probe, t0, t1)
    d = np.array(delivered, dtype=float) / 1e3
    i = np.array(issued, dtype=float) / 1e3
    if d.size == 0:
        raise RuntimeError('no command arrived in the window')
    return {'commands': len(samples), 'expected': expected,
            'missed': max(0, expected - len(samples)),
            'late': int(np.sum(d > 1e6 / rate)), 'overruns': overruns,
            'median_us': float(np.median(d)), 'p99_us': float(np.percentile(d, 99)),
            'max_us': float(np.max(d)), 'issue_median_us': float(np.median(i)),
            'drive': drive, 'cpu': {k: 100.0 * v for k, v in cpu.items()}}


def _at_drive(probe: Probe, t0: int, t1: int) -> dict[str, float] | None:
    """Sample stamp -> the RPDO carrying its command on the bus (µs: median, p99, max, and
    the share of commands found), or None without a sniffer. A command is matched to the
    first RPDO after its issue (within 50 ms) whose target is its speed in drive units;
    commands of speed 0 are left out (their frames cannot be told from a stop's)."""
    if not probe.rpdo:
        return None if probe.sniffing is False else {'found': 0.0, 'frames': 0.0}
    frames = sorted(probe.rpdo)
    times = np.array([f[0] for f in frames], dtype=np.int64)
    latency, tried = [], 0
    seen: set[int] = set()
    for cmd_ns, sample_ns in probe.source:
        value = probe.value.get(cmd_ns)
        if not t0 <= sample_ns < t1 or sample_ns in seen or value is None:
            continue
        seen.add(sample_ns)
        target = int(round(value * UNITS_PER_RAD_S))
        if target == 0:
            continue
        tried += 1
        i = int(np.searchsorted(times, cmd_ns))
        while i < len(frames) and frames[i][0] - cmd_ns < 50_000_000:
            if frames[i][1] == target:
                latency.append(frames[i][0] - sample_ns)
                break
            i += 1
    if not latency:
        return {'found': 0.0, 'frames': float(len(frames)), 'tried': float(tried)}
    a = np.array(latency, dtype=float) / 1e3
    return {'median_us': float(np.median(a)), 'p99_us': float(np.percentile(a, 99)),
            'max_us': float(np.max(a)), 'found': len(latency) / max(1, tried)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true', help='200 Hz, 3 s, four variants')
    parser.add_argument('--rates', default='200,500,1000')
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument('--variants', default=','.join(VARIANTS))
    parser.add_argument('--before', default=BEFORE_REF,
                        help='git commit of the "before" variant (default %(default)s)')
    opts = parser.parse_args()
    if opts.quick:
        opts.rates, opts.seconds = '200', 3.0
        opts.variants = 'baseline,after-single,after,composed'
    variants = [v for v in opts.variants.split(',') if v]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        parser.error(f'unknown variant {", ".join(bad)}; known: {", ".join(VARIANTS)}')
    if 'before' in variants and not opts.before:
        parser.error('the before variant needs --before REF')
    rates = [float(r) for r in opts.rates.split(',')]
    print(f'# closed-loop latency, {os.cpu_count()} cores, {opts.seconds:g} s per run '
          f'(sample stamp -> command at a subscriber in another process)\n')
    print('| rate Hz | variant | commands | missed | late | median µs | p99 µs | max µs | '
          'at issue µs | x baseline | CPU % per process |')
    print('|---|---|---|---|---|---|---|---|---|---|---|')
    at_drive = []
    with tempfile.TemporaryDirectory(prefix='bench_loop_') as tmp:
        work = Path(tmp)
        try:
            for rate in rates:
                base = None
                for variant in variants:
                    f = measure(variant, rate, opts.seconds, work, opts.before)
                    if variant == 'baseline':
                        base = f['median_us']
                    ratio = f'{f["median_us"] / base:.2f}' if base else 'n/a'
                    cpu = ', '.join(f'{k} {v:.0f}' for k, v in f['cpu'].items())
                    print(f'| {rate:g} | {variant} | {f["commands"]}/{f["expected"]} | '
                          f'{f["missed"]} | {f["late"]} | {f["median_us"]:.0f} | '
                          f'{f["p99_us"]:.0f} | {f["max_us"]:.0f} | '
                          f'{f["issue_median_us"]:.0f} | {ratio} | {cpu} '
                          f'(sum {sum(f["cpu"].values()):.0f}) |', flush=True)
                    if f['drive'] is not None:
                        at_drive.append((rate, f['drive']))
            for rate, dr in at_drive:
                if 'median_us' in dr:
                    print(f'\nhardware, {rate:g} Hz: sample stamp -> its RPDO on the CAN bus: '
                          f'median {dr["median_us"]:.0f} µs, p99 {dr["p99_us"]:.0f} µs, max '
                          f'{dr["max_us"]:.0f} µs ({100 * dr["found"]:.0f} % of the non-zero '
                          'commands matched to a frame)', flush=True)
                else:
                    print(f'\nhardware, {rate:g} Hz: no RPDO matched a command ({dr})',
                          flush=True)
        finally:
            subprocess.run(['git', '-C', str(ROOT), 'worktree', 'prune'], capture_output=True)


if __name__ == '__main__':
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    main()
