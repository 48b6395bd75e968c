"""Start node executables as separate processes, as a launch file would, and stop them cleanly.

There is no ``ros2 launch`` from PyPI; this is the small piece of it the project needs: each
node is its own process (the console script of the same name), with its parameter file, extra
``--ros-args``, one ``ROS_DOMAIN_ID`` for the whole graph, and logs to files. Stopping sends
SIGINT (the nodes' clean shutdown), then SIGTERM, then SIGKILL after timeouts.

A graph can stand for one host of several: ``prefix`` runs every process under a command
that execs it, e.g. ``['ip', 'netns', 'exec', 'rig_pc']`` (a network namespace; the pid
and process group stay the node's, so stopping reaches it), and ``env`` carries the host's
discovery settings (``doc/two_pcs.md``).
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Mapping, Sequence

from his_control.domains import DomainClaim, claim_domain
from his_control.orchestration.description import param_text


@dataclass
class NodeProcess:
    """One running node process and where its output goes."""

    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path
    log_file: IO[bytes] = field(repr=False)

    def alive(self) -> bool:
        """True while the process runs."""
        return self.popen.poll() is None

    def log_tail(self, lines: int = 20) -> str:
        """The last lines the node printed."""
        self.log_file.flush()
        try:
            text = self.log_path.read_text(errors='replace')
        except OSError:
            return ''
        return '\n'.join(text.splitlines()[-lines:])


def executable(name: str) -> str:
    """Path of a console script: beside this interpreter first (a venv), then on PATH."""
    here = Path(sys.executable).parent / name
    if here.exists():
        return str(here)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f'executable {name} not found beside {sys.executable} '
                                'nor on PATH: is his_control installed?')
    return found


#: Each process gets SIGTERM when the thread that started it ends (util-linux ``setpriv
#: --pdeathsig``, which execs it: the same pid): a job or test killed by SIGKILL leaves no
#: node running (a motor_drive left behind would hold the drive; nodes left on a domain that
#: is claimed again would join the next graph). Graphs are started from main threads only.
DIE_WITH_PARENT: list[str] = (['setpriv', '--pdeathsig', 'TERM']
                              if shutil.which('setpriv') else [])


class Graph:
    """A set of node processes sharing one domain; a context manager that stops them all."""

    def __init__(self, domain_id: int, log_dir: str | os.PathLike[str],
                 env: Mapping[str, str] | None = None, prefix: Sequence[str] = ()) -> None:
        """``env``: the processes' environment (default this one's); ``prefix``: a command
        every process is started under, which must ``exec`` it (``nice``, ``ip netns exec``):
        stopping signals the process group of the pid started."""
        self.domain_id = domain_id
        self.prefix = list(prefix)
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        self.env['ROS_DOMAIN_ID'] = str(domain_id)
        self.env.setdefault('PYTHONUNBUFFERED', '1')
        self.env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
        self.nodes: list[NodeProcess] = []

    def start(self, exe: str, name: str | None = None,
              params_files: Sequence[str | os.PathLike[str]] = (),
              params: Mapping[str, object] | None = None,
              remaps: Mapping[str, str] | None = None,
              namespace: str | None = None, nice: int = 0) -> NodeProcess:
        """Start ``exe`` with ``--ros-args``; ``name`` renames the node (``-r __node:=``);
        ``nice`` > 0 runs it at that lower CPU priority (``nice -n``; the same pid)."""
        cmd = [executable(exe), '--ros-args']
        if nice:
            cmd = ['nice', '-n', str(int(nice)), *cmd]
        node_name = name or exe
        if name:
            cmd += ['-r', f'__node:={name}']
        if namespace:
            cmd += ['-r', f'__ns:={namespace}']
        for pf in params_files:
            cmd += ['--params-file', str(pf)]
        for key, value in (params or {}).items():
            cmd += ['-p', f'{key}:={param_text(value)}']
        for src, dst in (remaps or {}).items():
            cmd += ['-r', f'{src}:={dst}']
        return self.start_command(node_name, cmd)

    def start_command(self, name: str, argv: Sequence[str]) -> NodeProcess:
        """Start any command ``argv`` as one of the graph's processes (under its prefix, with
        its environment, logged to ``<name>.log``, stopped with the rest)."""
        log_path = self.log_dir / f'{name}.log'
        log_file = open(log_path, 'wb')  # noqa: SIM115 (closed in stop())
        popen = subprocess.Popen([*DIE_WITH_PARENT, *self.prefix, *argv], stdout=log_file,
                                 stderr=subprocess.STDOUT, env=self.env,
                                 start_new_session=True)
        proc = NodeProcess(name, popen, log_path, log_file)
        self.nodes.append(proc)
        return proc

    def check_alive(self) -> None:
        """Raise RuntimeError naming any node that has exited, with the end of its log."""
        for proc in self.nodes:
            if not proc.alive():
                raise RuntimeError(f'node {proc.name} exited with code {proc.popen.returncode}:'
                                   f'\n{proc.log_tail()}')

    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGINT every node, then SIGTERM, then SIGKILL; close the logs."""
        self._stop(self.nodes, timeout_s)

    def stop_node(self, proc: NodeProcess, timeout_s: float = 5.0) -> None:
        """Stop one node the same way and forget it (its log stays)."""
        self._stop([proc], timeout_s)
        self.nodes.remove(proc)

    def _stop(self, nodes: list[NodeProcess], timeout_s: float) -> None:
        for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 2.0),
                            (signal.SIGKILL, 2.0)):
            live = [p for p in nodes if p.alive()]
            if not live:
                break
            for proc in live:
                try:
                    os.killpg(proc.popen.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait_s
            for proc in live:
                try:
                    proc.popen.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        for proc in nodes:
            proc.log_file.close()

    def __enter__(self) -> Graph:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


_HELD: list[DomainClaim] = []


def free_domain_id() -> int:
    """Claim a free domain id (his_control.domains) and hold it for this process's life."""
    claim = claim_domain()
    _HELD.append(claim)
    return claim.domain_id
