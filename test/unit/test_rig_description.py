"""The one rig description: config/rig.yaml holds the rig's constants once; the nodes that
model the rig take them as defaults (their own file still overrides), offline and at start."""
from __future__ import annotations

from pathlib import Path

import pytest

from his_control.core.errors import ConfigError
from his_control.core.params import from_flat, to_flat
from his_control.core.rig_description import (RIG_PARAMETERS, RigDescription,
                                              load_node_config, load_rig, rig_defaults)
from his_control.sim.rig import SimRigParams

CONFIG = Path(__file__).resolve().parents[2] / 'config'


def test_the_shipped_rig_file_holds_the_defaults() -> None:
    assert load_rig(CONFIG / 'rig.yaml') == RigDescription()


@pytest.mark.parametrize('node', sorted(RIG_PARAMETERS))
def test_node_files_leave_the_rig_constants_to_the_rig_file(node: str) -> None:
    text = (CONFIG / f'{node}.yaml').read_text()
    own = [name for name in RIG_PARAMETERS[node]
           if f' {name.split(".")[-1]}:' in text]
    assert own == [], f'{node}.yaml repeats {own}: they belong in rig.yaml'
    values = load_node_config(CONFIG / f'{node}.yaml', node)
    rig = to_flat(RigDescription())
    for name, field in RIG_PARAMETERS[node].items():
        assert values[name] == rig[field], name


def test_a_node_file_overrides_and_names_its_rig_file(tmp_path: Path) -> None:
    rig_file = tmp_path / 'my_rig.yaml'
    rig_file.write_text('rig:\n  lever_arm_m: 0.6\n  lead_m_per_rev: 0.01\n')
    (tmp_path / 'sim_rig.yaml').write_text(
        f'sim_rig:\n  ros__parameters:\n    rig_file: {rig_file}\n'
        '    actuator:\n      lead_m_per_rev: 0.002\n')
    values = load_node_config(tmp_path / 'sim_rig.yaml', 'sim_rig')
    assert values['lvdt.lever_arm_m'] == 0.6            # the rig file it names
    assert values['actuator.lead_m_per_rev'] == 0.002   # the node's own file wins
    assert values['actuator.travel_limit_m'] == 0.04    # not in that rig file: the default
    p = from_flat(SimRigParams, values)
    assert p.lvdt.lever_arm_m == 0.6 and p.actuator.lead_m_per_rev == 0.002
    # a node that models nothing of the rig takes nothing
    assert rig_defaults('lvdt_left', RigDescription()) == {}


@pytest.mark.parametrize('text, match', [
    ('- 1\n- 2\n', 'expected a mapping with the key rig'),
    ('rig:\n  lever_arm_m: -1.0\n', 'lever_arm_m'),
    ('rig:\n  lever_arm: 0.5\n', 'lever_arm'),
    ('rig:\n  lever_arm_m: 0.5\nextra: 1\n', 'unknown keys extra'),
    ('rig: [\n', 'cannot read rig file'),
])
def test_a_bad_rig_file_is_refused_in_one_line(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / 'rig.yaml'
    path.write_text(text)
    with pytest.raises(ConfigError, match=match) as err:
        load_rig(path)
    assert '\n' not in str(err.value)
