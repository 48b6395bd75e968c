"""The one graph description: every node's config file exists and names the node, the loop
starts in order with the layered parameters, and an unknown node is refused."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import pytest

from his_control.core.params import load_node_yaml
from his_control.orchestration.description import (LOOP, NODES, SIM_TIME, lockstep_rig,
                                                   start_loop, start_node)


class FakeGraph:
    """Records what would be started."""

    def __init__(self) -> None:
        self.started: list[dict[str, Any]] = []

    def start(self, exe: str, name: str | None = None,
              params_files: Sequence[str | Path] = (),
              params: Mapping[str, object] | None = None,
              remaps: Mapping[str, str] | None = None,
              namespace: str | None = None, nice: int = 0) -> str:
        self.started.append({'exe': exe, 'name': name, 'files': [Path(p) for p in params_files],
                             'params': dict(params or {}), 'remaps': remaps,
                             **({'nice': nice} if nice else {})})
        return name or exe


@pytest.mark.parametrize('name', sorted(NODES))
def test_each_config_file_exists_and_has_the_nodes_section(name: str) -> None:
    spec = NODES[name]
    path = spec.config_file()
    if path is None:
        return
    assert path.is_file(), path
    assert load_node_yaml(path, spec.name)


def test_the_loop_starts_in_order_with_layered_parameters(tmp_path: Path) -> None:
    graph = FakeGraph()
    extra = tmp_path / 'over.yaml'
    procs = start_loop(graph, common=SIM_TIME, rig=lockstep_rig(0.1, 2.0),
                       params={'lqr_controller': {'mode': 'active'},
                               'lvdt_left': {'side': 'right', 'use_sim_time': False}},
                       params_files=[extra])
    assert list(procs) == list(LOOP)
    assert [s['name'] or s['exe'] for s in graph.started] == list(LOOP)
    rig, left, right, estimator, controller = graph.started
    assert rig['params'] == {'publish_clock': True, 'lockstep': True, 'real_time_factor': 2.0,
                             'lockstep_timeout_s': 0.1}
    assert 'use_sim_time' not in rig['params']
    assert left['exe'] == right['exe'] == 'lvdt_driver'
    # the caller's own parameters come last: they override the fixed ones
    assert left['params'] == {'side': 'right', 'use_sim_time': False}
    assert right['params'] == {'side': 'right', 'use_sim_time': True}
    assert controller['params'] == {'use_sim_time': True, 'mode': 'active'}
    assert estimator['files'] == [NODES['roll_estimator'].config_file(), extra]


def test_a_node_without_config_and_an_unknown_node() -> None:
    graph = FakeGraph()
    start_node(graph, 'mcap_recorder', params={'output': 'x'})
    assert graph.started == [{'exe': 'mcap_recorder', 'name': None, 'files': [],
                              'params': {'output': 'x'}, 'remaps': None}]
    with pytest.raises(KeyError, match='not a node of the graph: nope'):
        start_loop(graph, names=('sim_rig', 'nope'))
    assert len(graph.started) == 1           # nothing started before the refusal


def test_a_lower_priority_reaches_every_node_of_the_loop() -> None:
    graph = FakeGraph()
    start_loop(graph, nice=5)
    assert [s.get('nice') for s in graph.started] == [5] * len(LOOP)
