"""One bag per stage: ``mcap_recorder`` started for a stage, waited on, caught up, stopped.

The job starts a recorder before a stage moves the rig and waits until its status (on
``/diagnostics``) says it records every topic of the stage that has a publisher now and holds
the parameters of the stage's nodes; at the end of the stage it waits until the recorder has
written a message logged at or after the stage's last instant (its ``newest_log_time_ns``),
then stops it with SIGINT (the recorder closes the bag: footer, metadata.yaml) and checks
that it exited cleanly. Every wait ends on an event the recorder reports, never on a time.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Sequence

from his_control.orchestration.description import NODES
from his_control.orchestration.graph import Graph, NodeProcess
from his_control.orchestration.harness import Diag, GraphProbe
from his_control.orchestration.operator import StageError

STATUS = 'mcap_recorder: bag'
#: Seconds a node has to answer the recorder's parameter requests (a loaded machine).
PARAMETER_TIMEOUT_S = 10.0


class StageRecorder:
    """``mcap_recorder`` on ``topics`` into ``bag`` (a new folder), for one stage."""

    def __init__(self, probe: GraphProbe, graph: Graph, bag: Path, topics: Sequence[str],
                 sim_time: bool, description: str, log_name: str) -> None:
        self.probe, self.graph, self.bag, self.topics = probe, graph, bag, tuple(topics)
        self.since = time.monotonic()
        self.proc: NodeProcess | None = graph.start(
            NODES['mcap_recorder'].executable, name=log_name, params={
                'use_sim_time': sim_time, 'topics': ','.join(self.topics),
                'output': str(bag), 'description': description,
                'parameter_timeout_s': PARAMETER_TIMEOUT_S})

    def status(self) -> Diag | None:
        """The newest status of this recorder (one recorder runs at a time)."""
        found = self.probe.diags_of(STATUS, self.since)
        return found[-1] if found else None

    def present(self) -> int:
        """How many of the stage's topics have a publisher now."""
        return sum(1 for t in self.topics if self.probe.node.count_publishers(t) > 0)

    def _holds(self, d: Diag, nodes: Sequence[str]) -> bool:
        have = {n.strip() for n in d.values.get('parameters_of', '').split(',')}
        return all('/' + n.lstrip('/') in have for n in nodes)

    def wait_ready(self, nodes: Sequence[str], timeout_s: float = 90.0) -> None:
        """Until the recorder records every topic that has a publisher, has written a
        message and holds the parameters of ``nodes``; StageError after ``timeout_s``."""
        def ready() -> bool:
            d = self.status()
            return d is not None and int(d.values.get('topics', 0)) >= self.present() and \
                int(d.values.get('messages_written', 0)) > 0 and self._holds(d, nodes)
        self.probe.wait(f'the recorder of {self.bag.name} to record every topic and hold the '
                        f'parameters of {", ".join(nodes)}', ready, timeout_s)

    def finish(self, end_ns: int, stall_s: float = 60.0) -> None:
        """Until the recorder has written up to ``end_ns`` (its clock), then stop it and
        check its exit; StageError if it stalls, exits badly, or the bag is missing."""
        def newest() -> int:
            d = self.status()
            return int(d.values.get('newest_log_time_ns', 0)) if d is not None else 0
        self.probe.wait(f'the recorder of {self.bag.name} to write up to the stage\'s end',
                        lambda: newest() >= end_ns, stall_s, progress=newest)
        self.stop()

    def stop(self) -> None:
        """Stop the recorder (SIGINT: it closes the bag); StageError if it did not exit 0."""
        proc, self.proc = self.proc, None
        if proc is None:
            return
        self.graph.stop_node(proc, timeout_s=20.0)
        code = proc.popen.returncode
        if code != 0:
            raise StageError(f'the recorder of {self.bag} exited with code {code}:\n'
                             f'{proc.log_tail()}')
        if not (self.bag / 'metadata.yaml').is_file():
            raise StageError(f'the recorder wrote no bag in {self.bag}')
