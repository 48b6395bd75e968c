"""Parameter dataclasses: validation, dotted names, and the shipped YAML files."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml

from his_control.core.actuator import ActuatorParams
from his_control.core.errors import ConfigError
from his_control.core.params import flat_fields, from_flat, load_node_yaml, to_flat
from his_control.core.rig_description import load_node_config
from his_control.sim.rig import SimRigParams

CONFIG = Path(__file__).resolve().parents[2] / 'config'


def test_defaults_are_valid_and_flatten() -> None:
    flat = to_flat(SimRigParams())
    assert flat['actuator.max_speed_rad_s'] == 314.0
    assert flat['drop.target_peak_deg'] == 4.56
    assert set(flat) == set(flat_fields(SimRigParams))


@pytest.mark.parametrize('values,match', [
    ({'actuator.max_speed_rad_s': -1.0}, 'greater than 0'),
    ({'actuator.max_speed_rad_s': 'fast'}, 'expected a number'),
    ({'drop.mode': 'bounce'}, 'must be one of step, release'),
    ({'lvdt.noise_std_v': float('nan')}, 'finite'),
    ({'physics_rate_hz': 1000.0, 'publish_rate_hz': 300.0}, 'whole multiple'),
    ({'real_time_factor': 5.0}, 'publish_clock'),
    ({'lvdt.seed': 1.5}, 'integer'),
    ({'publish_clock': 1}, 'true or false'),
    ({'actuator.no_such_thing': 1.0}, 'unknown parameter'),
])
def test_bad_values_are_refused_with_the_reason(values: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        from_flat(SimRigParams, values)


def test_change_keeps_the_rest() -> None:
    base = from_flat(SimRigParams, {'publish_rate_hz': 100.0})
    changed = from_flat(SimRigParams, {'fault_left.mode': 'stuck'}, base=base)
    assert changed.publish_rate_hz == 100.0 and changed.fault_left.mode == 'stuck'
    assert base.fault_left.mode == 'none'


def test_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        ActuatorParams().max_speed_rad_s = 1.0  # type: ignore[misc]


def test_shipped_sim_rig_yaml_loads_with_matching_types() -> None:
    values = load_node_config(CONFIG / 'sim_rig.yaml', 'sim_rig')     # with rig.yaml
    fields = flat_fields(SimRigParams)
    defaults = to_flat(SimRigParams())
    assert set(values) == set(fields), 'the YAML should list every parameter'
    for name, value in values.items():
        # ROS refuses an int for a double parameter: the file must write 1.0, not 1.
        assert type(value) is type(defaults[name]), f'{name}: {value!r}'
    assert from_flat(SimRigParams, values) == SimRigParams()


def test_parameter_file_errors(tmp_path: Path) -> None:
    bad = tmp_path / 'p.yaml'
    bad.write_text(yaml.safe_dump({'sim_rig': {'parameters': {}}}))
    with pytest.raises(ConfigError, match='ros__parameters'):
        load_node_yaml(bad, 'sim_rig')
    bad.write_text('sim_rig: [')
    with pytest.raises(ConfigError, match='cannot read'):
        load_node_yaml(bad, 'sim_rig')
