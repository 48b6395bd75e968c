"""The shipped Foxglove layout (config/foxglove/his_control_layout.json) read for the tests:
the message paths it plots, split into topic, field path and modifier, and the joint order
each JointState index assumes (checked against the publishers in the unit test, against
decoded messages of the running graph in the end-to-end test)."""
from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Iterator

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / 'config' / 'foxglove' / 'his_control_layout.json'
#: Foxglove's math modifiers a plot path may end with.
MODIFIERS = ('@degrees', '@radians', '@abs', '@negative')
#: JointState topics: the joint at each index, and the source lines that publish that order.
JOINTS: dict[str, tuple[tuple[str, ...], list[tuple[str, str]]]] = {
    '/actuator/state': (('his_motor', 'his_piston'), [
        ('his_control/ros/sim_rig.py', "['his_motor', 'his_piston']"),
        ('his_control/ros/motor_drive.py', "['his_motor', 'his_piston']")]),
    '/actuator/speed_cmd': (('his_motor',), [
        ('his_control/ros/lqr_controller.py', "joint_state(stamp_ns, ['his_motor']")]),
    '/roll/estimate': (('roll', 'estimate_valid'), [
        ('his_control/ros/roll_estimator.py', "self._names = ['roll', 'estimate_valid'")]),
    '/sim/truth': (('roll', 'his_piston', 'his_motor', 'roll_actuator'), [
        ('his_control/ros/sim_rig.py', "['roll', 'his_piston', 'his_motor', 'roll_actuator'")]),
    '/disturbance/measured': (('roll_actuator',), [
        ('his_control/ros/roll_actuator.py', 'joint_state(instant, [JOINT]')]),
}
_INDEXED = re.compile(r'(position|velocity|effort)\[(\d+)\]')


def load() -> dict[str, Any]:
    """The layout document."""
    return json.loads(LAYOUT.read_text())


def paths(doc: dict[str, Any]) -> Iterator[tuple[str, str, str]]:
    """(panel id, kind 'path' or 'topic', value) of every topic or message path named."""
    for pid, cfg in doc['configById'].items():
        for p in cfg.get('paths', []):
            yield pid, 'path', p['value']
        if 'topicPath' in cfg:
            yield pid, 'topic', cfg['topicPath']
        if 'topicToRender' in cfg:
            yield pid, 'topic', cfg['topicToRender']


def split(value: str) -> tuple[str, str, str]:
    """'/roll/estimate.position[0].@degrees' -> (topic, field path, modifier)."""
    modifier = ''
    for mod in MODIFIERS:
        if value.endswith('.' + mod):
            value, modifier = value[:-len(mod) - 1], mod
    topic, _, path = value.partition('.')
    return topic, path, modifier


def joint_at(topic: str, path: str) -> str | None:
    """The joint a JointState path (``position[1]``) of ``topic`` indexes, or None."""
    m = _INDEXED.fullmatch(path)
    if topic not in JOINTS or not m:
        return None
    names = JOINTS[topic][0]
    index = int(m.group(2))
    if index >= len(names):
        raise AssertionError(f'{topic}.{path}: beyond the joints {names}')
    return names[index]


def evaluate(message: Any, path: str) -> Any:
    """The value ``path`` (``a.b[0].c``) names in a decoded message (dicts and lists)."""
    value = message
    for part in path.split('.'):
        m = re.fullmatch(r'([a-z_][a-z0-9_]*)(?:\[(\d+)\])?', part)
        assert m, part
        value = value[m.group(1)]
        if m.group(2) is not None:
            value = value[int(m.group(2))]
    return value
