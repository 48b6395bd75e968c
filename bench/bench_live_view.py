#!/usr/bin/env python3
"""Benchmark (not a test): the loop's latency without and with ``live_view`` serving clients.

One graph (the loop as separate processes, ``bench_loop.py``'s ``after`` variant: rig -> two
LVDT drivers -> estimator -> controller, active, traced), measured in windows one after the
other in the same run:

1. ``no view``: the loop alone;
2. ``view, N clients``: ``live_view`` started with ``config/live_view.yaml`` (as shipped:
   niced, best effort, the layout's topics) and N clients subscribed to every channel it
   advertises (the layout's topics; by default N = 2);
3. ``view, no client``: the clients gone, the view still up (it subscribes to nothing).

Latency as in ``bench_loop.py``: from the LVDT sample's stamp to the command that used it at
a subscriber in another process; with CPU % per process and the messages the clients got.
The clients are this script (``--client``): a minimal WebSocket client on the standard library
(the subprotocol ``foxglove.sdk.v1``, subscribe to every channel, count the binary frames), so
the benchmark needs neither Node.js nor a network.

    .venv/bin/python bench/bench_live_view.py --quick          # 200 Hz, 3 s windows
    .venv/bin/python bench/bench_live_view.py                  # 200 Hz, 30 s windows
    .venv/bin/python bench/bench_live_view.py --view-param nice:=0 --view-param best_effort:=false
"""
from __future__ import annotations

import argparse
import base64
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from sensor_msgs.msg import JointState, TimeReference

from his_control.orchestration.description import free_tcp_port
from his_control.orchestration.graph import Graph, free_domain_id
from his_control.ros.runner import make_executor

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_loop import (PROBE_QOS, STALL_S, Probe, _check, figures,  # noqa: E402
                        start_variant)
from procstat import cpu_seconds  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SUBPROTOCOL = 'foxglove.sdk.v1'


# --- the client ---------------------------------------------------------------------------
def _read_exact(sock: socket.socket, n: int) -> bytes:
    buf = b''
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError('server closed the connection')
        buf += chunk
    return buf


def _send(sock: socket.socket, opcode: int, payload: bytes) -> None:
    """One masked frame (a client must mask)."""
    mask = os.urandom(4)
    n = len(payload)
    head = bytes([0x80 | opcode])
    if n < 126:
        head += bytes([0x80 | n])
    elif n < 1 << 16:
        head += bytes([0x80 | 126]) + struct.pack('!H', n)
    else:
        head += bytes([0x80 | 127]) + struct.pack('!Q', n)
    sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))


def client(port: int) -> None:
    """Connect, subscribe to every advertised channel, count frames until SIGTERM; print the
    counts as JSON."""
    counts = {'messages': 0, 'bytes': 0, 'channels': 0}
    sock = socket.create_connection(('127.0.0.1', port))
    try:
        key = base64.b64encode(os.urandom(16)).decode()
        sock.sendall((f'GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n'
                      f'Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n'
                      f'Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {SUBPROTOCOL}'
                      '\r\n\r\n').encode())
        head = b''
        while b'\r\n\r\n' not in head:
            head += _read_exact(sock, 1)
        if b' 101 ' not in head.split(b'\r\n')[0]:
            raise ConnectionError(f'handshake refused: {head.splitlines()[0]!r}')
        next_id = 0
        while True:
            b0, b1 = _read_exact(sock, 2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack('!H', _read_exact(sock, 2))[0]
            elif n == 127:
                n = struct.unpack('!Q', _read_exact(sock, 8))[0]
            payload = _read_exact(sock, n)
            opcode = b0 & 0x0F
            if opcode == 2:
                counts['messages'] += 1
                counts['bytes'] += n
            elif opcode == 1:
                msg = json.loads(payload)
                if msg.get('op') == 'advertise':
                    subs = []
                    for ch in msg['channels']:
                        subs.append({'id': next_id, 'channelId': ch['id']})
                        next_id += 1
                    counts['channels'] += len(subs)
                    _send(sock, 1, json.dumps({'op': 'subscribe',
                                               'subscriptions': subs}).encode())
            elif opcode == 9:
                _send(sock, 10, payload)
            elif opcode == 8:
                break
    except (SystemExit, KeyboardInterrupt, ConnectionError):
        pass
    finally:
        try:
            _send(sock, 8, struct.pack('!H', 1000))     # a clean close
        except OSError:
            pass
        sock.close()
        print(json.dumps(counts), flush=True)


# --- the measurement ----------------------------------------------------------------------
class ViewStatus:
    """The newest ``live_view: server`` status."""

    def __init__(self) -> None:
        self.values: dict[str, str] = {}

    def on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == 'live_view: server':
                self.values = {kv.key: kv.value for kv in status.values}


def run(rate: float, seconds: float, clients: int, view_params: dict[str, str],
        work: Path) -> list[tuple[str, dict[str, object], dict[str, float]]]:
    """The windows of one run: (name, figures, CPU % of the view and the clients)."""
    domain = free_domain_id()
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=domain)
    node = rclpy.create_node('live_view_bench_probe', context=ctx)
    probe, view = Probe(), ViewStatus()
    node.create_subscription(JointState, 'actuator/speed_cmd', probe.on_cmd, PROBE_QOS)
    node.create_subscription(TimeReference, 'actuator/speed_cmd/source', probe.on_source,
                             PROBE_QOS)
    node.create_subscription(DiagnosticArray, '/diagnostics', probe.on_diag, PROBE_QOS)
    node.create_subscription(DiagnosticArray, '/diagnostics', view.on_diag, PROBE_QOS)
    executor = make_executor('events', ctx)
    executor.add_node(node)

    def spin_for(s: float) -> None:
        end = time.monotonic() + s
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def spin_until(what: str, done: object) -> None:
        end = time.monotonic() + STALL_S
        while not done():  # type: ignore[operator]
            if time.monotonic() > end:
                raise RuntimeError(f'{what}: not within {STALL_S:g} s ({view.values})')
            _check(graph)
            spin_for(0.1)

    def window(name: str, pids: dict[str, int], extra: dict[str, int]) -> None:
        both = {**pids, **extra}
        cpu0 = {k: cpu_seconds(p) for k, p in both.items()}
        t0 = time.time_ns()
        spin_for(seconds)
        t1 = time.time_ns()
        cpu1 = {k: cpu_seconds(p) for k, p in both.items()}
        _check(graph)
        spin_for(0.5)
        f = figures(probe, t0, t1, rate, {k: (cpu1[k] - cpu0[k]) / seconds for k in pids}, 0)
        f['load'] = os.getloadavg()[0]      # the machine's, at the window's end
        out.append((name, f, {k: 100.0 * (cpu1[k] - cpu0[k]) / seconds for k in extra}))

    out: list[tuple[str, dict[str, object], dict[str, float]]] = []
    procs: list[subprocess.Popen[str]] = []
    try:
        with Graph(domain, work / 'logs') as graph:
            pids = start_variant('after', rate, graph, work, '')
            spin_until('warm-up', lambda: len(probe.source) >= rate * 2)
            spin_for(1.0)
            window('no view', pids, {})
            port = free_tcp_port()
            params = {'port': str(port), **view_params}
            cmd = [str(Path(sys.executable).parent / 'live_view'), '--ros-args',
                   '--params-file', str(ROOT / 'config' / 'live_view.yaml')]
            for k, v in params.items():
                cmd += ['-p', f'{k}:={v}']
            view_proc = graph.start_command('live_view', cmd)
            spin_until('live_view up', lambda: int(view.values.get('topics_served', 0)) >= 5)
            for i in range(clients):
                procs.append(subprocess.Popen(
                    [sys.executable, __file__, '--client', str(port)],
                    stdout=subprocess.PIPE, text=True))
            spin_until(f'{clients} clients subscribed', lambda: int(
                view.values.get('clients_subscribed', 0)) >= clients)
            spin_for(1.0)
            extra = {'live_view': view_proc.popen.pid,
                     **{f'client{i + 1}': p.pid for i, p in enumerate(procs)}}
            window(f'view, {clients} clients', pids, extra)
            got = []
            for p in procs:
                p.terminate()
                got.append(json.loads(p.communicate(timeout=10)[0].strip().splitlines()[-1]))
            procs.clear()
            out[-1][2]['client messages/s'] = sum(g['messages'] for g in got) / seconds / \
                max(1, len(got))
            spin_until('clients gone', lambda: int(
                view.values.get('clients_subscribed', 1)) == 0)
            window('view, no client', pids, {'live_view': view_proc.popen.pid})
    finally:
        for p in procs:
            p.kill()
            p.wait()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--quick', action='store_true', help='3 s windows')
    parser.add_argument('--rate', type=float, default=200.0)
    parser.add_argument('--seconds', type=float, default=30.0)
    parser.add_argument('--clients', type=int, default=2)
    parser.add_argument('--view-param', action='append', default=[],
                        help='NAME:=VALUE for live_view (after config/live_view.yaml)')
    parser.add_argument('--client', type=int, metavar='PORT', help=argparse.SUPPRESS)
    opts = parser.parse_args()
    if opts.client is not None:
        client(opts.client)
        return
    if opts.quick:
        opts.seconds = 3.0
    view_params = dict(item.split(':=', 1) for item in opts.view_param)
    print(f'# loop latency without and with live_view, {os.cpu_count()} cores, '
          f'{opts.rate:g} Hz, {opts.seconds:g} s per window, one run; live_view params: '
          f'config/live_view.yaml {view_params or ""}\n')
    print('| window | commands | missed | late | median µs | p99 µs | max µs | '
          'loop CPU % (sum) | view and clients CPU % | messages/s per client | load (1 min) |')
    print('|---|---|---|---|---|---|---|---|---|---|---|')
    with tempfile.TemporaryDirectory(prefix='bench_live_view_') as tmp:
        for name, f, extra in run(opts.rate, opts.seconds, opts.clients, view_params,
                                  Path(tmp)):
            rate = extra.pop('client messages/s', None)
            cpu = f['cpu']
            assert isinstance(cpu, dict)
            print(f'| {name} | {f["commands"]}/{f["expected"]} | {f["missed"]} | '
                  f'{f["late"]} | {f["median_us"]:.0f} | {f["p99_us"]:.0f} | '
                  f'{f["max_us"]:.0f} | {sum(cpu.values()):.0f} | '
                  f'{", ".join(f"{k} {v:.1f}" for k, v in extra.items()) or "-"} | '
                  f'{"-" if rate is None else f"{rate:.0f}"} | {f["load"]:.1f} |', flush=True)


if __name__ == '__main__':
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    main()
