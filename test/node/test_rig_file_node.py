"""Each node that models the rig reads the rig file at start: its constants are the defaults,
the node's own parameters still win, and an unreadable rig file is refused with the reason."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from rclpy.parameter import Parameter

from his_control.core.errors import HisControlError
from his_control.ros.lqr_controller import LqrControllerNode
from his_control.ros.roll_estimator import RollEstimatorNode
from his_control.ros.sim_rig import SimRigNode

RIG = ('rig:\n  lever_arm_m: 0.45\n  lead_m_per_rev: 0.004\n  moment_gain_nm_per_m: 1500.0\n'
       '  travel_limit_m: 0.03\n  max_speed_rad_s: 200.0\n')


def _node(cls: Any, ctx: Any, **params: Any) -> Any:
    return cls(context=ctx, parameter_overrides=[Parameter(k, value=v)
                                                 for k, v in params.items()])


def test_the_rig_file_sets_the_defaults_and_own_values_win(ros_context: Any,
                                                           tmp_path: Path) -> None:
    rig_file = tmp_path / 'rig.yaml'
    rig_file.write_text(RIG)
    rig = _node(SimRigNode, ros_context, rig_file=str(rig_file),
                **{'actuator.max_speed_rad_s': 250.0})
    est = _node(RollEstimatorNode, ros_context, rig_file=str(rig_file))
    ctrl = _node(LqrControllerNode, ros_context, rig_file=str(rig_file))
    try:
        a = rig.binding.value.actuator
        assert (a.lead_m_per_rev, a.moment_gain_nm_per_m, a.travel_limit_m) == \
            (0.004, 1500.0, 0.03)
        assert a.max_speed_rad_s == 250.0                      # its own -p wins
        assert rig.binding.value.lvdt.lever_arm_m == 0.45
        assert rig.get_parameter('actuator.lead_m_per_rev').value == 0.004   # ros2 param get
        e = est.binding.value
        assert (e.lever_arm_m, e.lead_m_per_rev, e.moment_gain_nm_per_m) == (0.45, 0.004, 1500.0)
        c = ctrl.binding.value
        assert (c.design.lead_m_per_rev, c.design.moment_gain_nm_per_m, c.max_speed_rad_s) == \
            (0.004, 1500.0, 200.0)
        assert c.travel_limit_m == 0.035                       # its own soft limit, not the rig's
        assert rig.describe_parameter('rig_file').read_only
    finally:
        for node in (rig, est, ctrl):
            node.destroy_node()


@pytest.mark.parametrize('cls', [SimRigNode, RollEstimatorNode, LqrControllerNode])
def test_an_unreadable_rig_file_is_refused(ros_context: Any, tmp_path: Path, cls: Any) -> None:
    bad = tmp_path / 'rig.yaml'
    bad.write_text('rig:\n  lead_m_per_rev: -0.005\n')
    with pytest.raises(HisControlError, match='lead_m_per_rev'):
        _node(cls, ros_context, rig_file=str(bad))
    with pytest.raises(HisControlError, match='cannot read rig file .*missing.yaml'):
        _node(cls, ros_context, rig_file=str(tmp_path / 'missing.yaml'))
