"""Two hosts on one machine: two network namespaces joined by a veth pair, each a "PC" of the
two-PC set-up (``doc/two_pcs.md``), and the Fast DDS profile that confines a host's DDS
traffic to its address on the link.

    with HostPair(tag=str(os.getpid())) as pair:
        rig = Graph(domain, logs / 'rig', env=pair.rig.env(work), prefix=pair.rig.prefix)
        ...

:meth:`HostPair.__enter__` makes both namespaces (``lo`` up in each, the veth's ends moved in
and addressed); every exit path deletes them (the veth goes with them), and a failure half-way
deletes what was made. :func:`unavailable` says why namespaces cannot be made here (not root,
no ``ip``, a container without the capability), for a test to skip with.

Pure: no ROS import.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

from his_control.core.units import NS
from his_control.recording.bag_reader import Bag
from his_control.resources import config_path

#: The shipped template (placeholders SELF_ADDRESS, PEER_ADDRESS).
PROFILE_TEMPLATE = 'fastdds/two_pcs.xml'
#: Environment variables that would override the profile's discovery (rmw and rcl read them).
_DISCOVERY_VARS = ('ROS_STATIC_PEERS', 'ROS_LOCALHOST_ONLY', 'ROS_DISCOVERY_SERVER',
                   'ROS_SUPER_CLIENT', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                   'FASTDDS_DEFAULT_PROFILES_FILE', 'RMW_FASTRTPS_USE_QOS_FROM_XML')


class NamespaceError(RuntimeError):
    """Namespaces or the link between them could not be made (the message says which)."""


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=20)


def _must(*args: str) -> str:
    done = _ip(*args)
    if done.returncode != 0:
        raise NamespaceError(f'ip {" ".join(args)}: {(done.stderr or done.stdout).strip()}')
    return done.stdout


def fastdds_profile(self_address: str, peer_address: str) -> str:
    """The shipped profile (:data:`PROFILE_TEMPLATE`) for a host at ``self_address`` whose
    peer is at ``peer_address``."""
    text = config_path(PROFILE_TEMPLATE).read_text()
    return text.replace('SELF_ADDRESS', self_address).replace('PEER_ADDRESS', peer_address)


def discovery_env(profile: str | os.PathLike[str],
                  base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default this process's environment) with the Fast DDS profile ``profile``
    in force: both profile variables (Fast DDS 2.x reads FASTRTPS_..., 3.x FASTDDS_...),
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT`` (rmw_fastrtps then changes nothing of the
    profile's discovery) and no other discovery setting (static peers, localhost only, a
    discovery server) inherited."""
    env = {k: v for k, v in dict(os.environ if base is None else base).items()
           if k not in _DISCOVERY_VARS}
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile)
    env['FASTDDS_DEFAULT_PROFILES_FILE'] = str(profile)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'
    env['RMW_IMPLEMENTATION'] = 'rmw_fastrtps_cpp'
    return env


@dataclass
class Host:
    """One namespace ("PC"): its name, its end of the link and that end's address."""

    namespace: str
    interface: str
    address: str
    peer_address: str

    @property
    def prefix(self) -> list[str]:
        """The command prefix that runs a process on this host (``ip netns exec``: it execs,
        so the pid is the process's own)."""
        return ['ip', 'netns', 'exec', self.namespace]

    def write_profile(self, folder: str | os.PathLike[str]) -> Path:
        """This host's Fast DDS profile, written into ``folder``; its path."""
        path = Path(folder) / f'fastdds_{self.namespace}.xml'
        path.write_text(fastdds_profile(self.address, self.peer_address))
        return path

    def env(self, folder: str | os.PathLike[str],
            base: Mapping[str, str] | None = None) -> dict[str, str]:
        """The environment of this host's processes: :func:`discovery_env` with this host's
        profile (written into ``folder``)."""
        return discovery_env(self.write_profile(folder), base)

    def counters(self) -> dict[str, dict[str, int]]:
        """Per interface of this host: {'rx_bytes', 'rx_packets', 'tx_bytes', 'tx_packets'}."""
        return interface_counters(self.namespace)


def interface_counters(namespace: str | None = None) -> dict[str, dict[str, int]]:
    """The byte and packet counters of every interface of ``namespace`` (None: this
    process's own namespace)."""
    args = ['-n', namespace] if namespace else []
    out = json.loads(_must(*args, '-s', '-j', 'link', 'show'))
    counters = {}
    for link in out:
        stats = link.get('stats64') or link.get('stats') or {}
        counters[link['ifname']] = {f'{way}_{what}': int(stats.get(way, {}).get(what, 0))
                                    for way in ('rx', 'tx') for what in ('bytes', 'packets')}
    return counters


class HostPair:
    """Two namespaces, ``his_rig_<tag>`` and ``his_ana_<tag>``, joined by a veth pair
    (``hr<tag>`` / ``ha<tag>``) on ``subnet``.1 and .2 (/24); a context manager."""

    def __init__(self, tag: str, subnet: str = '10.231.0') -> None:
        self.tag = tag
        self.rig = Host(f'his_rig_{tag}', f'hr{tag}'[:15], f'{subnet}.1', f'{subnet}.2')
        self.analysis = Host(f'his_ana_{tag}', f'ha{tag}'[:15], f'{subnet}.2', f'{subnet}.1')
        self._made: list[str] = []

    def create(self) -> None:
        """Make both namespaces and the link; NamespaceError (all undone) on a failure."""
        try:
            for host in (self.rig, self.analysis):
                _must('netns', 'add', host.namespace)
                self._made.append(host.namespace)
                _must('-n', host.namespace, 'link', 'set', 'lo', 'up')
            _must('link', 'add', self.rig.interface, 'type', 'veth',
                  'peer', 'name', self.analysis.interface)
            for host in (self.rig, self.analysis):
                _must('link', 'set', host.interface, 'netns', host.namespace)
                _must('-n', host.namespace, 'addr', 'add', f'{host.address}/24',
                      'dev', host.interface)
                _must('-n', host.namespace, 'link', 'set', host.interface, 'up')
        except BaseException:
            self.delete()
            raise

    def delete(self) -> None:
        """Delete the namespaces (the veth ends inside go with them) and a veth left behind
        in this namespace (a failure between making it and moving it); idempotent."""
        for name in reversed(self._made):
            _ip('netns', 'del', name)
        self._made.clear()
        for interface in (self.rig.interface, self.analysis.interface):
            if _ip('link', 'show', interface).returncode == 0:
                _ip('link', 'del', interface)

    def namespaces(self) -> list[str]:
        """The namespaces made and not yet deleted."""
        return list(self._made)

    def __enter__(self) -> HostPair:
        self.create()
        return self

    def __exit__(self, *exc: object) -> None:
        self.delete()


def unavailable() -> str | None:
    """Why two namespaces joined by a veth pair cannot be made here, or None if they can
    (tried: made and deleted at once)."""
    if shutil.which('ip') is None:
        return 'no ip command (iproute2) on this machine'
    probe = HostPair(f'p{os.getpid()}', subnet='10.232.0')
    try:
        probe.create()
    except (NamespaceError, OSError, subprocess.SubprocessError) as exc:
        return f'cannot make network namespaces and a veth pair here: {exc}'
    finally:
        probe.delete()
    return None


def static_peers_env(host: Host, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment-only alternative to the profile: ``ROS_AUTOMATIC_DISCOVERY_RANGE=
    LOCALHOST`` with ``ROS_STATIC_PEERS`` = the other host (rmw_fastrtps: unicast discovery
    to 127.0.0.1 and the peer, UDPv4 on every interface and shared memory)."""
    env = {k: v for k, v in dict(os.environ if base is None else base).items()
           if k not in _DISCOVERY_VARS}
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_STATIC_PEERS'] = host.peer_address
    env['RMW_IMPLEMENTATION'] = 'rmw_fastrtps_cpp'
    return env


def bag_stamps(bag: Bag, topic: str) -> list[int]:
    """The header stamps (ns) of every message of ``topic`` in ``bag``, in log-time order."""
    return [int(m.header.stamp.sec) * NS + int(m.header.stamp.nanosec)
            for _, m in bag.decoded(topic)]


def completeness(bag: Sequence[int], reference: Sequence[int]) -> dict[str, int]:
    """The bag's stamps of a topic against a reference subscriber's (one that heard the
    publisher throughout), over the bag's span (its first to its last stamp): how many each
    has there, the reference's missing from the bag, the bag's not in the reference and the
    bag's repeated ones. Every message published in the span is in the bag when
    ``missing == extra == duplicates == 0``."""
    if not bag:
        return {'bag': 0, 'reference': len(reference), 'missing': len(reference), 'extra': 0,
                'duplicates': 0}
    lo, hi = min(bag), max(bag)
    ref = Counter(s for s in reference if lo <= s <= hi)
    got = Counter(bag)
    return {'bag': len(bag), 'reference': sum(ref.values()),
            'missing': sum((ref - got).values()), 'extra': sum((got - ref).values()),
            'duplicates': len(bag) - len(got)}
