"""The graph over two hosts: the loop on the rig PC, the recorder and a monitor on the
analysis PC, each PC a network namespace of this machine joined by a veth pair
(:class:`his_control.orchestration.hosts.HostPair`; ``doc/two_pcs.md``).

On the rig host: the five-node loop (the rig on its own clock in lock step with the
controller, at most real time; the controller active) and a probe that hears the loop's
reliable streams where they are published. On the analysis host: ``mcap_recorder`` recording
them and a monitor (``host_probe``) that must hear ``roll/estimate`` and
``actuator/speed_cmd`` from the rig host's nodes. Discovery is configured as on two PCs: the
shipped Fast DDS profile (``config/fastdds/two_pcs.xml``: UDPv4 on the veth address only,
unicast initial peers, no shared memory), or environment only
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` + ``ROS_STATIC_PEERS``).

Checked: the bag holds every message of the loop's reliable streams published over its span
(the set of header stamps equals the rig probe's between the bag's first and last, none
repeated; the monitor on the analysis host too); the recorder closed the bag and counted no
sequence gap on them; the bytes the rig host sent on its veth are at least the bag's payload
of those streams (so they crossed the link, not shared memory); a participant in this test's
own (root) namespace on the same domain heard none of it. The loop's latency across hosts
is measured by ``bench/bench_two_hosts.py`` (no timing is asserted here).

Skipped, with the reason, where namespaces cannot be made (not root, no iproute2, no
CAP_NET_ADMIN).
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from his_control.domains import claim_domain  # noqa: E402
from his_control.orchestration.description import (SIM_TIME, lockstep_rig,  # noqa: E402
                                                   start_loop, start_node)
from his_control.orchestration.graph import Graph  # noqa: E402
from his_control.orchestration.host_probe import DEEP, read_status  # noqa: E402
from his_control.orchestration.hosts import (HostPair, bag_stamps, completeness,  # noqa: E402
                                             static_peers_env, unavailable)
from his_control.recording.bag_reader import read_bag  # noqa: E402

#: The loop's reliable streams (JointState, header-stamped): the bag must hold every message.
CHECKED = ('roll/estimate', 'actuator/speed_cmd', 'sim/truth', 'actuator/state')
#: What the recorder records: the loop's reliable streams and the diagnostics (the best-effort
#: LVDT streams are claimed lossless nowhere; here they would only load the machine).
RECORDED = (*CHECKED, 'roll/measured', '/diagnostics')
#: What the monitor on the analysis host must hear from the rig host, and from whom.
HEARD = {'roll/estimate': 'roll_estimator', 'actuator/speed_cmd': 'lqr_controller'}
#: Estimates the bag is to span (200 Hz: 5 s of rig time).
SPAN = 1000
#: The graphs coming up and discovering each other (an event; generous on a loaded machine).
START_S = 180.0
#: A wait with progress fails when its count has not moved for this long.
STALL_S = 30.0
#: A process's clean exit after SIGINT (the recorder drains its queue and closes the bag; a
#: loaded machine takes long): then SIGTERM, SIGKILL.
STOP_S = 60.0
#: The rig in lock step with the controller on its own clock (each sample waits for its
#: command, at most 2 s of wall time), at most real time; the loop at a lower CPU priority
#: than the recorder and the probes. What is checked is the path across hosts, not whether a
#: machine loaded by others keeps a real-time loop fed: in real time, with the load of
#: other runs at 10-16 on 2 cores, sim_rig itself starved and its reliable writers
#: (KEEP_LAST 100) overwrote samples before the recorder, or the probe on the same host, had
#: them (hundreds each, different ones).
RIG = lockstep_rig(2.0, 1.0)
LOOP_NICE = 5
LOOP_PARAMS = {'lqr_controller': {'autostart': True, 'mode': 'active'}}


def probe_argv(out: Path, name: str, topics: tuple[str, ...]) -> list[str]:
    """The command of a host_probe writing to ``out``."""
    argv = [sys.executable, '-m', 'his_control.orchestration.host_probe', '--out', str(out),
            '--name', name]
    for topic in topics:
        argv += ['--topic', f'{topic}=sensor_msgs/msg/JointState']
    return argv


class RootListener:
    """A participant in this process's (the root) namespace on the test's domain, default
    discovery: it must hear nothing of the two hosts. Spun by every wait of the test."""

    def __init__(self, domain_id: int) -> None:
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node('root_listener', context=self.ctx)
        self.heard = 0
        for topic in HEARD:
            self.node.create_subscription(JointState, topic, self._on_message, DEEP)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def _on_message(self, _msg: JointState) -> None:
        self.heard += 1

    def others(self) -> list[str]:
        """The nodes it sees besides itself."""
        return sorted(n for n in self.node.get_node_names() if n != 'root_listener')

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@pytest.fixture
def host_pair() -> Iterator[HostPair]:
    """Two fresh namespaces joined by a veth pair, deleted afterwards (also on failure)."""
    reason = unavailable()
    if reason is not None:
        pytest.skip(reason)
    with HostPair(f'{os.getpid()}') as pair:
        yield pair
    listed = subprocess.run(['ip', 'netns', 'list'], capture_output=True, text=True).stdout
    left = [h.namespace for h in (pair.rig, pair.analysis) if h.namespace in listed]
    assert not left, f'namespaces left: {left}'


@pytest.mark.parametrize('discovery', ['profile', 'static_peers'])
def test_loop_and_recorder_on_two_hosts(host_pair: HostPair, tmp_path: Path,
                                        discovery: str) -> None:
    pair = host_pair
    bag_dir = tmp_path / 'bag'
    rig_file, monitor_file = tmp_path / 'rig_probe.json', tmp_path / 'monitor.json'
    if discovery == 'profile':
        rig_env, ana_env = pair.rig.env(tmp_path), pair.analysis.env(tmp_path)
    else:
        rig_env, ana_env = static_peers_env(pair.rig), static_peers_env(pair.analysis)
    with claim_domain() as claim:
        root = RootListener(claim.domain_id)
        rig = Graph(claim.domain_id, tmp_path / 'logs' / 'rig', env=rig_env,
                    prefix=pair.rig.prefix)
        ana = Graph(claim.domain_id, tmp_path / 'logs' / 'analysis', env=ana_env,
                    prefix=pair.analysis.prefix)
        graphs = (rig, ana)

        def until(what: str, predicate: Callable[[], bool], timeout_s: float,
                  progress: Callable[[], object] | None = None) -> None:
            """Spin the root listener until ``predicate()``; fail naming ``what`` after
            ``timeout_s`` (with ``progress``: once it has not changed for STALL_S), or
            at once when a process of either host has exited."""
            deadline = time.monotonic() + timeout_s
            seen = progress() if progress else None
            while not predicate():
                for graph in graphs:
                    graph.check_alive()
                if progress is not None and (now := progress()) != seen:
                    seen, deadline = now, time.monotonic() + STALL_S
                if time.monotonic() > deadline:
                    raise AssertionError(f'timed out waiting for {what}')
                root.executor.spin_once(timeout_sec=0.05)

        def status(path: Path) -> dict[str, Any]:
            return read_status(path) or {'topics': {}, 'recorder': {}, 'nodes': []}

        def count(path: Path, topic: str) -> int:
            return int(status(path)['topics'].get(topic, {}).get('count') or 0)

        try:
            start = time.monotonic()
            rig_probe = rig.start_command('rig_probe', probe_argv(rig_file, 'rig_probe',
                                                                  CHECKED))
            start_loop(rig, common=SIM_TIME, rig=RIG, params=LOOP_PARAMS, nice=LOOP_NICE)
            until('the rig probe hearing the loop', lambda: all(
                count(rig_file, t) > 0 for t in CHECKED), START_S)
            before = {h.namespace: h.counters() for h in (pair.rig, pair.analysis)}
            recorder = start_node(ana, 'mcap_recorder', params={
                'topics': ','.join(RECORDED), 'output': str(bag_dir)})
            monitor = ana.start_command('monitor', probe_argv(monitor_file, 'monitor',
                                                              tuple(HEARD)))

            def heard_across() -> bool:
                s = status(monitor_file)
                return all(s['topics'].get(t, {}).get('count') and
                           node in s['topics'][t]['publishers'] for t, node in HEARD.items()) \
                    and int(s['recorder'].get('topics', 0)) >= len(RECORDED) \
                    and int(s['recorder'].get('messages_written', 0)) > 0
            until('the analysis host hearing the loop and the recorder recording it',
                  heard_across, START_S)
            up_s = time.monotonic() - start
            first = count(monitor_file, 'roll/estimate')
            until(f'{SPAN} more estimates on the analysis host',
                  lambda: count(monitor_file, 'roll/estimate') >= first + SPAN, STALL_S,
                  progress=lambda: count(monitor_file, 'roll/estimate'))
            for graph in graphs:
                graph.check_alive()
            # The recorder first (SIGINT: it closes the bag), then the probes, which heard
            # the streams throughout (their final files hold every stamp).
            ana.stop_node(recorder, timeout_s=STOP_S)
            closing = '\n'.join(recorder.log_path.read_text(errors='replace')
                                .splitlines()[-5:])
            assert recorder.popen.returncode == 0, closing
            for graph, proc in ((ana, monitor), (rig, rig_probe)):
                graph.stop_node(proc, timeout_s=STOP_S)
            after = {h.namespace: h.counters() for h in (pair.rig, pair.analysis)}
            root_heard, root_sees = root.heard, root.others()
        finally:
            ana.stop()
            rig.stop()
            root.close()

    assert 'mcap_recorder: closed' in closing, closing
    rig_rows, monitor_rows = read_status(rig_file), read_status(monitor_file)
    assert rig_rows and rig_rows['final'] and monitor_rows and monitor_rows['final']
    bag = read_bag(bag_dir)
    assert bag.ok, bag.damage
    # The recorder's sequence gaps: none on the reliable streams (the best-effort sensor
    # streams may lose samples on a loaded machine; they are not claimed).
    lost = monitor_rows['recorder'].get('lost_by_topic', '')
    assert not [t for t in CHECKED if f'/{t} ' in f'{lost} '], \
        f'the recorder lost messages of reliable streams: {lost} (load {os.getloadavg()})'
    report = [f'{discovery}: both hosts up and hearing each other {up_s:.1f} s after the '
              f'start; bag: {len(bag.messages)} messages; {closing.splitlines()[-1]}; '
              f'lost by topic: {lost}']
    payload = 0
    for topic in CHECKED:
        stamps = bag_stamps(bag, topic)
        payload += sum(len(m.data) for m in bag.on(topic))
        reference = [row[0] for row in rig_rows['topics'][topic]['rows']]
        found = completeness(stamps, reference)
        report.append(f'  {topic}: {found}')
        assert found['missing'] == found['extra'] == found['duplicates'] == 0, \
            (topic, found, f'load {os.getloadavg()}')
        if topic in HEARD:
            # The monitor, a second subscriber on the analysis host, over its own span.
            heard = completeness([r[0] for r in monitor_rows['topics'][topic]['rows']],
                                 reference)
            report.append(f'  {topic} at the monitor: {heard}')
            assert heard['missing'] == heard['extra'] == heard['duplicates'] == 0, \
                (topic, 'monitor', heard)
    assert completeness(bag_stamps(bag, 'roll/estimate'), [])['bag'] >= SPAN

    def delta(ns: str, interface: str, key: str) -> int:
        return after[ns][interface][key] - before[ns].get(interface, {}).get(key, 0)
    rig_ns, ana_ns = pair.rig.namespace, pair.analysis.namespace
    for ns, interface in ((rig_ns, pair.rig.interface), (rig_ns, 'lo'),
                          (ana_ns, pair.analysis.interface), (ana_ns, 'lo')):
        report.append(f'  {ns} {interface}: tx {delta(ns, interface, "tx_bytes")} B '
                      f'{delta(ns, interface, "tx_packets")} packets, rx '
                      f'{delta(ns, interface, "rx_bytes")} B')
    report.append(f'  payload of the checked streams in the bag: {payload} B; root '
                  f'namespace heard {root_heard} messages, saw nodes {root_sees}')
    print('\n'.join(report))
    # Every checked message crossed the link: the rig host sent at least their payload on it.
    assert delta(rig_ns, pair.rig.interface, 'tx_bytes') >= payload
    assert delta(ana_ns, pair.analysis.interface, 'rx_bytes') >= payload
    assert root_heard == 0 and root_sees == [], (root_heard, root_sees)
