"""A sweep's frequency response again from its recording (analysis/fvi_bag).

A sweep with ranging and refinement (its plan grows: probe, sweep, refinement) runs on the
simulated rig without ROS; what the node would publish goes into a bag as the recorder writes
it (the moment on ``disturbance/roll_moment``, the measured roll on ``roll/measured``, the
plans on ``fvi/progress`` as they grow, the node's parameters in the context). From the bag
alone the analysis must give the session's own points, every one, bit for bit.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from his_control.analysis.fvi_bag import SweepBagError, sweep_from_bag, write_sweep
from his_control.analysis.fvi_report import analyse_points
from his_control.core.fvi import FviParams, FviSession, plan_to_json
from his_control.core.params import from_flat, to_flat
from his_control.core.units import NS
from his_control.recording.bag_reader import read_bag
from his_control.recording.bag_writer import BagContext, BagWriter, qos_profile
from his_control.recording.schemas import full_schema, type_hash
from his_control.sim.fvi_harness import measured_roll, run_on_rig
from his_control.sim.fvi_unknown import t0
from his_control.sim.rig import RigOutputs, RigSimulator, SimRigParams

TS = get_typestore(Stores.ROS2_JAZZY)
V3, WR, DS = ('geometry_msgs/msg/Vector3Stamped', 'geometry_msgs/msg/WrenchStamped',
              'diagnostic_msgs/msg/DiagnosticStatus')
SWEEP = {'excitation': 'multisine', 'count': 8, 'f_min_hz': 0.5, 'measure_periods': 2,
         'settle_min_s': 3.0, 'ranging.enabled': True, 'refine.enabled': True,
         'refine.max_passes': 1, 'refine.lines_per_pass': 2,
         # tighter than this short sweep gets: one refinement pass runs (and says so)
         'refine.wn_tolerance_pct': 1e-4}


def _stamp(t_ns: int) -> Any:
    return TS.types['builtin_interfaces/msg/Time'](sec=t_ns // NS, nanosec=t_ns % NS)


def _header(t_ns: int) -> Any:
    return TS.types['std_msgs/msg/Header'](stamp=_stamp(t_ns), frame_id='rig')


def _recorded_sweep() -> tuple[FviSession, list[tuple[int, float]], list[tuple[int, str]]]:
    """The session run to its end, the measured roll it was fed, and each plan it grew."""
    params = from_flat(FviParams, SWEEP)
    session = FviSession(params)
    rig = RigSimulator(from_flat(SimRigParams, {'lvdt.seed': 3}), t0())
    rolls: list[tuple[int, float]] = []
    plans: list[tuple[int, str]] = []

    def observe(out: RigOutputs) -> None:
        roll = measured_roll(out, rig.params.lvdt)
        if roll is not None:
            rolls.append((out.t_ns, roll))
        if session.plan_start_ns is not None and (
                not plans or plans[-1][1] != plan_to_json(session.plan)):
            plans.append((out.t_ns, plan_to_json(session.plan)))
    run_on_rig(session, rig, observer=observe)
    return session, rolls, plans


def _write(path: Path, session: FviSession, rolls: list[tuple[int, float]],
           plans: list[tuple[int, str]], params: dict[str, Any] | None) -> None:
    node = {**to_flat(session.params), 'roll_topic': 'roll/measured', 'roll_type': 'vector3',
            'use_sim_time': True} if params is None else params
    ctx = BagContext('fvi_bag test', {'/fvi_sweep': node} if node else {})
    w = BagWriter(path, context=ctx)
    for topic, t in (('/roll/measured', V3), ('/disturbance/roll_moment', WR),
                     ('/fvi/progress', DS)):
        w.add_topic(topic, t, full_schema(t), [qos_profile('reliable')], type_hash(t))
    rows: list[tuple[int, str, bytes]] = []
    V = TS.types['geometry_msgs/msg/Vector3']
    for t_ns, roll in rolls:
        rows.append((t_ns, '/roll/measured', bytes(TS.serialize_cdr(TS.types[V3](
            header=_header(t_ns), vector=V(x=roll, y=0.0, z=0.0)), V3))))
    W = TS.types['geometry_msgs/msg/Wrench']
    for t_ns, u in zip(*session.commands.arrays()):
        rows.append((int(t_ns), '/disturbance/roll_moment', bytes(TS.serialize_cdr(
            TS.types[WR](header=_header(int(t_ns)), wrench=W(
                force=V(x=0.0, y=0.0, z=0.0), torque=V(x=float(u), y=0.0, z=0.0))), WR))))
    KV = TS.types['diagnostic_msgs/msg/KeyValue']
    for k, (t_ns, plan) in enumerate(plans + [(plans[-1][0] + 1, plans[-1][1])]):
        state = 'done' if k == len(plans) else 'running'
        values = {'state': state, 'plan': plan, 'plan_start_ns': str(session.plan_start_ns)}
        rows.append((t_ns, '/fvi/progress', bytes(TS.serialize_cdr(TS.types[DS](
            level=b'\x00'[0], name='fvi_sweep', message=state, hardware_id='fvi_sweep',
            values=[KV(key=a, value=b) for a, b in values.items()]), DS))))
    for t_ns, topic, data in sorted(rows, key=lambda r: r[0]):
        w.write(topic, data, t_ns, t_ns)
    w.close()


@pytest.fixture(scope='module')
def sweep() -> tuple[FviSession, list[tuple[int, float]], list[tuple[int, str]]]:
    return _recorded_sweep()


def test_the_points_of_a_grown_plan_come_again_from_the_bag(
        sweep: tuple[FviSession, list[tuple[int, float]], list[tuple[int, str]]],
        tmp_path: Path) -> None:
    session, rolls, plans = sweep
    assert session.state == 'done' and len(plans) >= 3        # probe, sweep, refinement
    kinds = {s.kind for s in session.plan.segments}
    assert {'probe', 'refine'} <= kinds
    _write(tmp_path / 'bag', session, rolls, plans, None)
    again = sweep_from_bag(read_bag(tmp_path / 'bag'))
    assert again.plan == session.plan and again.plan_start_ns == session.plan_start_ns
    assert again.state == 'done' and not again.lost
    assert len(again.points) == len(session.points)
    for a, b in zip(again.points, session.points):
        assert (a.f_hz, a.g, a.std, a.coherence, a.kind) == (b.f_hz, b.g, b.std, b.coherence,
                                                             b.kind)
    # The same fit (the probe's points left out by their kind), and its files.
    ours = analyse_points(again.points, again.params).model
    theirs = analyse_points(session.points, session.params).model
    assert ours is not None and theirs is not None
    assert np.array_equal(np.r_[ours.tf.num, ours.tf.den], np.r_[theirs.tf.num, theirs.tf.den])
    res = write_sweep(again, tmp_path / 'out')
    plan = json.loads((res.folder / 'plan.json').read_text())
    assert plan['plan_start_ns'] == session.plan_start_ns
    assert (res.folder / 'model.yaml').is_file()


def test_a_bag_without_the_sweep_says_what_is_missing(
        sweep: tuple[FviSession, list[tuple[int, float]], list[tuple[int, str]]],
        tmp_path: Path) -> None:
    session, rolls, plans = sweep
    _write(tmp_path / 'no_params', session, rolls, plans, {})
    with pytest.raises(SweepBagError, match='no parameters of /fvi_sweep'):
        sweep_from_bag(read_bag(tmp_path / 'no_params'))
    _write(tmp_path / 'no_plan', session, rolls, [(plans[0][0], '')], None)
    with pytest.raises(SweepBagError, match='no fvi/progress message with the plan'):
        sweep_from_bag(read_bag(tmp_path / 'no_plan'))
    _write(tmp_path / 'damaged_plan', session, rolls, [(plans[0][0], '{"kind": 1}')], None)
    with pytest.raises(SweepBagError, match='not an excitation plan'):
        sweep_from_bag(read_bag(tmp_path / 'damaged_plan'))
    # A recording that ends before the sweep did: the segments not measured are said.
    cut = [r for r in rolls if r[0] < session.plan_start_ns + session.plan.duration_ns // 2]
    _write(tmp_path / 'short', session, cut, plans, None)
    short = sweep_from_bag(read_bag(tmp_path / 'short'))
    assert short.lost and all('not measured to the end' in why for why in short.lost)
    assert len(short.points) < len(session.points)
