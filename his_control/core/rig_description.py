"""The one description of the rig: the physical constants that several nodes model.

The lever arm of the LVDTs, the ball-screw lead, the actuator's moment gain, the end stops and
the motor's speed limit are properties of the rig, not of a node: the rig simulator applies
them, the estimator and the controller's design model them, the motor drive enforces them.
``config/rig.yaml`` states each once::

    rig:
      lever_arm_m: 0.5
      lead_m_per_rev: 0.005
      ...

and every node that needs one takes its default from there (:func:`rig_defaults`, by the
parameter names of :data:`RIG_PARAMETERS`); a node's own parameter file, or ``-p``, still
overrides it for that node alone. Offline, :func:`load_node_config` merges them the same way,
so analysis sees what the node ran with.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from his_control.core.errors import ConfigError
from his_control.core.params import Params, from_flat, load_node_yaml, param, to_flat
from his_control.core.yaml_io import YamlError, load_yaml_file

#: The rig file's name in a config folder (beside the nodes' parameter files).
RIG_FILE = 'rig.yaml'


@dataclass(frozen=True)
class RigDescription(Params):
    """The rig's physical constants (SI)."""

    lever_arm_m: float = param(0.5, 'distance of each LVDT from the roll centre', lo=0.0,
                               lo_open=True, hi=10.0)
    lead_m_per_rev: float = param(0.005, 'ball-screw lead: piston travel per motor turn',
                                  lo=0.0, lo_open=True, hi=1.0)
    moment_gain_nm_per_m: float = param(1630.0, 'anti-roll moment of the HIS actuator per '
                                        'metre of piston travel', lo=0.0, lo_open=True,
                                        hi=1e9)
    travel_limit_m: float = param(0.04, 'piston travel to the mechanical end stops, each way',
                                  lo=0.0, lo_open=True, hi=1.0)
    max_speed_rad_s: float = param(314.0, 'motor speed limit (314 rad/s = 3000 rpm)', lo=0.0,
                                   lo_open=True, hi=1e4)


#: node (by its executable's node name) -> {its parameter: the rig field it defaults to}
RIG_PARAMETERS: dict[str, dict[str, str]] = {
    'sim_rig': {'lvdt.lever_arm_m': 'lever_arm_m',
                'actuator.lead_m_per_rev': 'lead_m_per_rev',
                'actuator.moment_gain_nm_per_m': 'moment_gain_nm_per_m',
                'actuator.travel_limit_m': 'travel_limit_m',
                'actuator.max_speed_rad_s': 'max_speed_rad_s'},
    'roll_estimator': {'lever_arm_m': 'lever_arm_m',
                       'lead_m_per_rev': 'lead_m_per_rev',
                       'moment_gain_nm_per_m': 'moment_gain_nm_per_m'},
    # the controller's own travel_limit_m is a soft limit inside the end stops: not the rig's
    'lqr_controller': {'design.lead_m_per_rev': 'lead_m_per_rev',
                       'design.moment_gain_nm_per_m': 'moment_gain_nm_per_m',
                       'max_speed_rad_s': 'max_speed_rad_s'},
    # the drive's own guard: the end stops themselves, the motor limit, the lead
    'motor_drive': {'lead_m_per_rev': 'lead_m_per_rev',
                    'travel_limit_m': 'travel_limit_m',
                    'max_speed_rad_s': 'max_speed_rad_s'},
}


def load_rig(path: str | Path) -> RigDescription:
    """The rig description in ``path`` (a mapping with one key, ``rig``); ConfigError, one
    line, if it cannot be read or a value is refused."""
    path = Path(path)
    try:
        doc = load_yaml_file(path)
    except YamlError as exc:
        raise ConfigError(f'cannot read rig file {path}: {exc}') from None
    if not isinstance(doc, Mapping) or not isinstance(doc.get('rig'), Mapping):
        raise ConfigError(f'rig file {path}: expected a mapping with the key rig')
    extra = sorted(str(k)[:40] for k in doc if k != 'rig')
    if extra:
        raise ConfigError(f'rig file {path}: unknown keys {", ".join(extra)}')
    try:
        return from_flat(RigDescription, dict(doc['rig']))
    except ConfigError as exc:
        raise ConfigError(f'rig file {path}: {exc}') from None


def rig_defaults(node: str, rig: RigDescription) -> dict[str, Any]:
    """The defaults ``node`` takes from ``rig`` ({its parameter name: value}); none for a node
    that models nothing of the rig."""
    values = to_flat(rig)
    return {name: values[field] for name, field in RIG_PARAMETERS.get(node, {}).items()}


def load_node_config(path: str | Path, node_name: str,
                     warn: Callable[[str], None] | None = None) -> dict[str, Any]:
    """What ``node_name`` runs with from its parameter file ``path``, flattened: the file's
    ``ros__parameters`` (:func:`load_node_yaml`) over, for a node that models the rig, the
    constants of the rig file it names (``rig_file``, found as the node finds it:
    :func:`his_control.resources.config_path`)."""
    from his_control.resources import config_path
    params = load_node_yaml(path, node_name, warn)
    node = node_name.lstrip('/')
    if node not in RIG_PARAMETERS:
        return params
    rig_file = params.get('rig_file', RIG_FILE)
    if not isinstance(rig_file, str):
        raise ConfigError(f'parameter file {path}: rig_file must be a file name')
    return {**rig_defaults(node, load_rig(config_path(rig_file))), **params}
