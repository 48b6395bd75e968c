"""The Foxglove layout shipped in config/foxglove/: every panel it names exists, every topic it
shows is a topic of the graph (the recorded topics of ``his_control.orchestration.description``,
typed as doc/nodes_and_topics.md says) that live_view's shipped config serves, and every
message path walks real fields of that type's ``.msg`` definition down to a number.

JointState arrays are parallel (name[i] goes with position[i]), so the layout indexes them;
the joint order each index assumes is checked against the publishers' source.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Iterator

import pytest
from foxglove_layout import JOINTS, joint_at, load, paths, split

from his_control.core.params import load_node_yaml
from his_control.orchestration.description import RECORDED_TOPICS
from his_control.recording.live_view import LiveViewParams
from his_control.recording.schemas import PRIMITIVES, definition_path
from his_control.resources import config_path

ROOT = Path(__file__).resolve().parents[2]
NUMBERS = PRIMITIVES - {'string', 'wstring'}


def _leaves(tree: Any) -> Iterator[str]:
    if isinstance(tree, str):
        yield tree
    elif isinstance(tree, dict):
        assert tree.get('direction') in ('row', 'column'), tree
        assert 0 < float(tree.get('splitPercentage', 50)) < 100
        yield from _leaves(tree['first'])
        yield from _leaves(tree['second'])
    else:
        raise AssertionError(f'not a layout node: {tree!r}')


def _panels(doc: dict[str, Any]) -> list[str]:
    found, todo = [], list(_leaves(doc['layout']))
    while todo:
        pid = todo.pop(0)
        found.append(pid)
        for tab in doc['configById'].get(pid, {}).get('tabs', []):
            todo += list(_leaves(tab['layout']))
    return found


#: Topics of the graph that doc/nodes_and_topics.md's topic table lacks (the real rig's load
#: cell: in the table of nodes, the roll_actuator row).
UNTABLED = {'/disturbance/measured': 'sensor_msgs/JointState'}


def topic_types() -> dict[str, str]:
    """Topic (full name) -> type, from doc/nodes_and_topics.md's topic table."""
    out = dict(UNTABLED)
    text = (ROOT / 'doc' / 'nodes_and_topics.md').read_text()
    for line in text.splitlines():
        cells = [c.strip() for c in line.split('|')]
        if len(cells) < 4 or not cells[1].startswith('`'):
            continue
        type_name = cells[2]
        if not re.fullmatch(r'[a-z_]+/[A-Za-z0-9]+', type_name):
            continue
        for topic in re.findall(r'`([^`]+)`', cells[1]):
            out['/' + topic.lstrip('/')] = type_name
    return out


def fields(type_name: str) -> dict[str, str]:
    """Field name -> type (as written, arrays with their brackets) of a ``.msg`` type."""
    pkg = type_name.split('/')[0]
    out = {}
    for raw in definition_path(type_name).read_text().splitlines():
        words = raw.split('#')[0].split()
        if len(words) < 2 or '=' in words[1] or (len(words) > 2 and words[2].startswith('=')):
            continue                  # empty, a comment, or a constant
        ftype, name = words[:2]
        base = re.sub(r'\[[^\]]*\]$', '', ftype).split('<=')[0]
        if base not in PRIMITIVES and '/' not in base:
            ftype = f'{pkg}/{ftype}'
        out[name] = ftype
    return out


def walk(type_name: str, path: str) -> str:
    """The primitive type ``path`` (``a.b[0].c``) ends on in ``type_name``; AssertionError
    naming the first part that does not exist."""
    current = type_name
    for part in path.split('.'):
        m = re.fullmatch(r'([a-z_][a-z0-9_]*)(\[(\d+)\])?', part)
        assert m, f'{type_name}: path part {part!r} is no field (index)'
        name, index = m.group(1), m.group(3)
        assert current not in PRIMITIVES, f'{type_name}: {path}: {current} has no fields'
        known = fields(current)
        assert name in known, f'{current} has no field {name} ({", ".join(known)})'
        ftype = known[name]
        is_array = ftype.endswith(']')
        assert is_array == (index is not None), f'{current}.{name} ({ftype}): index {part!r}'
        current = re.sub(r'\[[^\]]*\]$', '', ftype).split('<=')[0]
    return current


def test_every_panel_exists_and_every_config_is_used() -> None:
    doc = load()
    panels = _panels(doc)
    assert sorted(panels) == sorted(doc['configById']), 'panels in the layout == configs'
    kinds = {pid.split('!')[0] for pid in panels}
    assert {'Plot', 'DiagnosticSummary', 'RawMessages', 'Tab'} <= kinds


def test_every_topic_is_in_the_graph_and_served_by_the_shipped_config() -> None:
    doc = load()
    recorded = {'/' + t.lstrip('/') for topics in RECORDED_TOPICS.values() for t in topics}
    served = {'/' + t.lstrip('/') for t in LiveViewParams(**load_node_yaml(
        config_path('live_view.yaml'), 'live_view')).topic_list}
    topics = {split(value)[0] for _, _, value in paths(doc)}
    assert topics, 'the layout shows topics'
    assert topics <= recorded, f'not topics of the graph: {sorted(topics - recorded)}'
    assert topics <= served, f'not served by config/live_view.yaml: {sorted(topics - served)}'


def test_every_message_path_walks_real_fields_to_a_number() -> None:
    doc = load()
    types = topic_types()
    checked = 0
    for pid, kind, value in paths(doc):
        topic, path, modifier = split(value)
        assert topic in types, f'{pid}: {topic} is not in doc/nodes_and_topics.md'
        if kind == 'topic':
            if pid.startswith('DiagnosticSummary'):
                assert types[topic] == 'diagnostic_msgs/DiagnosticArray'
            continue
        assert path, f'{pid}: {value} names no field'
        end = walk(types[topic], path)
        assert end in NUMBERS, f'{pid}: {value} ends on {end}, not a number'
        if modifier in ('@degrees', '@radians'):
            assert end.startswith('float'), f'{pid}: {value}: an angle is a float'
        checked += 1
    assert checked >= 10


@pytest.mark.parametrize('topic', sorted(JOINTS))
def test_joint_indices_match_what_the_nodes_publish(topic: str) -> None:
    names, evidence = JOINTS[topic]
    for source, text in evidence:
        assert text in (ROOT / source).read_text(), \
            f'{source} no longer publishes {topic} as {names}: update the layout\'s indices'
    for pid, kind, value in paths(load()):
        t, path, _ = split(value)
        if t == topic:
            joint_at(t, path)          # raises beyond the joints


def test_the_layout_s_labels_name_the_joints_they_index() -> None:
    doc = load()
    for pid, _, value in paths(doc):
        topic, path, _ = split(value)
        joint = joint_at(topic, path)
        if joint is None:
            continue
        label = next(p['label'] for p in doc['configById'][pid]['paths']
                     if p['value'] == value)
        assert joint in label or joint == 'roll', f'{pid}: {value} is {joint}: {label!r}'
