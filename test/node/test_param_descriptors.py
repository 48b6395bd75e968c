"""Every node's parameters are described truthfully (what ``ros2 param describe`` shows).

* every field of every node's parameter dataclass has a description, and so has every
  parameter a node declares (``autostart``, ``executor``, ``use_sim_time`` included);
* ranges are what the dataclass accepts: the descriptor's bounds are accepted, the next
  number beyond them is refused (open bounds, ``lo_open``, start above ``lo``);
* a parameter that takes effect only at start is read-only, and one that is not read-only is
  taken at run time (set through the node, a changed valid value is never refused as
  start-only); ``use_sim_time`` is read-only everywhere.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Callable

import pytest

rclpy = pytest.importorskip('rclpy')

from rcl_interfaces.msg import ParameterDescriptor, ParameterType  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from his_control.analysis.fvi_report import NODE_ONLY  # noqa: E402
from his_control.core.controller import LqrControllerParams  # noqa: E402
from his_control.core.errors import ConfigError  # noqa: E402
from his_control.core.estimation import LIVE_PARAMS, RollEstimatorParams  # noqa: E402
from his_control.core.fvi import FviParams  # noqa: E402
from his_control.core.lvdt.params import LvdtDriverParams  # noqa: E402
from his_control.core.params import (Params, _check_field, flat_fields,  # noqa: E402
                                     read_only_names)
from his_control.recording.params import PlayerParams, RecorderParams  # noqa: E402
from his_control.ros import lvdt_driver, sim_rig  # noqa: E402
from his_control.ros.bag_player import BagPlayerNode  # noqa: E402
from his_control.ros.fvi_sweep import FviSweepNode, FviSweepParams  # noqa: E402
from his_control.ros.lqr_controller import LqrControllerNode  # noqa: E402
from his_control.ros.lvdt_driver import LvdtDriverNode  # noqa: E402
from his_control.ros.mcap_recorder import McapRecorderNode  # noqa: E402
from his_control.ros.motor_drive import MotorDriveNode, MotorDriveParams  # noqa: E402
from his_control.ros.params import descriptors  # noqa: E402
from his_control.ros.pressure_sensors import PressureSensorsNode  # noqa: E402
from his_control.ros.roll_actuator import RollActuatorNode  # noqa: E402
from his_control.core.pressure import PressureSensorsParams  # noqa: E402
from his_control.core.roll_actuator import RollActuatorParams  # noqa: E402
from his_control.ros.roll_estimator import RollEstimatorNode  # noqa: E402
from his_control.ros.runner import declare_executor  # noqa: E402
from his_control.ros.sim_rig import SimRigNode  # noqa: E402
from his_control.sim.rig import SimRigParams  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
BAG = ROOT / 'bags' / 'reference' / 'passive_step'

PARAMS: dict[str, type[Params]] = {
    'sim_rig': SimRigParams, 'lvdt_driver': LvdtDriverParams,
    'roll_estimator': RollEstimatorParams, 'lqr_controller': LqrControllerParams,
    'fvi_sweep': FviSweepParams, 'mcap_recorder': RecorderParams, 'bag_player': PlayerParams,
    'motor_drive': MotorDriveParams, 'pressure_sensors': PressureSensorsParams,
    'roll_actuator': RollActuatorParams}


# --- the dataclasses ----------------------------------------------------------------------
@pytest.mark.parametrize('node', list(PARAMS))
def test_every_field_has_a_description(node: str) -> None:
    missing = [name for name, f in flat_fields(PARAMS[node]).items()
               if len(f.metadata.get('description', '').strip()) < 5]
    assert missing == []


def _below(value: float | int, desc: ParameterDescriptor) -> float | int:
    return value - 1 if desc.type == ParameterType.PARAMETER_INTEGER else \
        math.nextafter(value, -math.inf)


def _above(value: float | int, desc: ParameterDescriptor) -> float | int:
    return value + 1 if desc.type == ParameterType.PARAMETER_INTEGER else \
        math.nextafter(value, math.inf)


def _accepts(cls: type[Params], name: str, value: Any) -> bool:
    f = flat_fields(cls)[name]
    try:
        _check_field(cls.__name__, f, value)
    except ConfigError:
        return False
    return True


@pytest.mark.parametrize('node', list(PARAMS))
def test_descriptor_ranges_are_what_the_dataclass_accepts(node: str) -> None:
    cls = PARAMS[node]
    checked = 0
    for name, desc in descriptors(cls).items():
        ranges = list(desc.floating_point_range) + list(desc.integer_range)
        meta = flat_fields(cls)[name].metadata
        assert bool(ranges) == (meta.get('lo') is not None or meta.get('hi') is not None), name
        for r in ranges:
            lo, hi = r.from_value, r.to_value
            assert _accepts(cls, name, lo), f'{name}: Min {lo} is refused'
            assert _accepts(cls, name, hi), f'{name}: Max {hi} is refused'
            if meta.get('lo') is not None:
                assert not _accepts(cls, name, _below(lo, desc)), f'{name}: below Min taken'
            if meta.get('hi') is not None:
                assert not _accepts(cls, name, _above(hi, desc)), f'{name}: above Max taken'
            if meta.get('lo_open'):
                assert lo > meta['lo'] and f'> {meta["lo"]:g}' in desc.description, name
            checked += 1
    assert checked > 0 or node == 'bag_player'


def test_open_bound_of_max_speed() -> None:
    """``max_speed_rad_s`` showed 'Min 0.0', and 0.0 was refused."""
    desc = descriptors(LqrControllerParams)['max_speed_rad_s']
    r = desc.floating_point_range[0]
    assert 0.0 < r.from_value < 1e-300 and r.to_value == 5000.0
    assert '(> 0' in desc.description


def test_read_only_marks_cover_the_nodes_start_only_rules() -> None:
    """What a node refuses at run time as start-only (its own rule) is declared read-only:
    such a parameter was writable in its descriptor (``physics_rate_hz``, ``side``,
    ``model_file``) and refused when set."""
    rig = {n for n in flat_fields(SimRigParams) if not n.startswith(sim_rig._LIVE_PREFIXES)}
    assert {'physics_rate_hz', 'model_file', 'actuator.max_speed_rad_s'} <= rig
    assert rig <= read_only_names(SimRigParams)
    driver = {n for n in flat_fields(LvdtDriverParams) if n.startswith(lvdt_driver._START_ONLY)}
    assert {'side', 'iio.channel'} <= driver <= read_only_names(LvdtDriverParams)
    # a live group (rate_check) is live in every member
    estimator = {n for n in flat_fields(RollEstimatorParams)
                 if n not in LIVE_PARAMS and n.split('.')[0] not in LIVE_PARAMS}
    assert 'model_file' in estimator and estimator <= read_only_names(RollEstimatorParams)
    assert 'autostart' in read_only_names(FviSweepParams)
    assert read_only_names(PlayerParams) == set(flat_fields(PlayerParams))


def test_fvi_analysis_knows_the_nodes_own_parameters() -> None:
    """his_fvi_analyze carries the names fvi_sweep adds to FviParams (a run's params.yaml
    holds them) and refuses any other: the two lists must agree."""
    assert set(flat_fields(FviSweepParams)) - set(flat_fields(FviParams)) == set(NODE_ONLY)


# --- the nodes ----------------------------------------------------------------------------
def _nodes(tmp_path: Path) -> dict[str, Callable[[Any], Any]]:
    return {
        'sim_rig': lambda ctx: SimRigNode(context=ctx),
        'lvdt_driver': lambda ctx: LvdtDriverNode(context=ctx, parameter_overrides=[
            Parameter('side', value='left')]),
        'roll_estimator': lambda ctx: RollEstimatorNode(context=ctx),
        'lqr_controller': lambda ctx: LqrControllerNode(context=ctx),
        'motor_drive': lambda ctx: MotorDriveNode(context=ctx),
        'fvi_sweep': lambda ctx: FviSweepNode(context=ctx, parameter_overrides=[
            Parameter('output_dir', value=str(tmp_path / 'fvi'))]),
        'mcap_recorder': lambda ctx: McapRecorderNode(context=ctx, parameter_overrides=[
            Parameter('topics', value='nothing_here'),
            Parameter('output', value=str(tmp_path / 'bag'))]),
        'bag_player': lambda ctx: BagPlayerNode(context=ctx, parameter_overrides=[
            Parameter('bag', value=str(BAG)), Parameter('publish_clock', value=False),
            Parameter('delay_s', value=60.0)]),
        'pressure_sensors': lambda ctx: PressureSensorsNode(context=ctx),
        'roll_actuator': lambda ctx: RollActuatorNode(context=ctx),
    }


def _other_value(value: Any, desc: ParameterDescriptor, f: dataclasses.Field[Any]) -> Any:
    """A valid value other than ``value`` for the field, or None when none is known."""
    meta = f.metadata
    if isinstance(value, bool):
        return not value
    if desc.type in (ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_INTEGER):
        r = (list(desc.floating_point_range) + list(desc.integer_range) or [None])[0]
        lo, hi = (r.from_value, r.to_value) if r is not None else (-math.inf, math.inf)
        if desc.type == ParameterType.PARAMETER_INTEGER:
            candidate = value + 1 if value + 1 <= hi else value - 1
        else:
            candidate = value * 1.01 if value != 0.0 else min(1e-3, hi)
            if not lo <= candidate <= hi:
                candidate = value * 0.99 if value != 0.0 else lo
        return candidate if lo <= candidate <= hi and candidate != value else None
    if meta.get('choices'):
        return next(c for c in meta['choices'] if c != value)
    return None


@pytest.mark.parametrize('node', list(PARAMS))
def test_declared_descriptors_match_what_the_node_takes(ros_context: Any, tmp_path: Path,
                                                        node: str) -> None:
    n = _nodes(tmp_path)[node](ros_context)
    try:
        declare_executor(n)                 # what the runner adds
        cls = PARAMS[node]
        fields = flat_fields(cls)
        expected = descriptors(cls)
        # Every declared parameter is described, the binding's as descriptors() says.
        for name in n._parameters:  # noqa: SLF001
            desc = n.describe_parameter(name)
            assert desc.description.strip(), f'{node}.{name} has no description'
            if name in expected:
                assert desc.read_only == expected[name].read_only, name
                assert list(desc.floating_point_range) == \
                    list(expected[name].floating_point_range), name
                assert list(desc.integer_range) == list(expected[name].integer_range), name
        assert n.describe_parameter('use_sim_time').read_only
        assert not n.set_parameters([Parameter('use_sim_time', value=True)])[0].successful
        frozen = read_only_names(cls)
        for name, f in fields.items():
            desc = n.describe_parameter(name)
            value = n.get_parameter(name).value
            other = _other_value(value, desc, f)
            if name in frozen:
                probe = other if other is not None else value
                result = n.set_parameters([Parameter(name, value=probe)])[0]
                assert not result.successful and 'read-only' in result.reason, name
            elif other is not None:
                result = n.set_parameters([Parameter(name, value=other)])[0]
                assert result.successful or 'only at start' not in result.reason, \
                    f'{node}.{name} is writable but refused: {result.reason}'
    finally:
        stop = getattr(n, 'stop', None)
        if callable(stop):
            stop()
        n.destroy_node()
