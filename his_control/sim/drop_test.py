"""Drop tests of the control chain on the simulated rig, without a ROS graph.

:func:`simulate_drop` passes each published sample of the rig through a
:class:`his_control.core.closed_loop.ControlChain` and applies the command it returns from
the next physics step on: the loop delay is one physics step plus the sample hold, less than
the graph's (which adds transport and scheduling).
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from his_control.core.units import NS
from his_control.core.closed_loop import ChainParams, ControlChain, DropTrace
from his_control.core.lti import TransferFunction
from his_control.sim.rig import RigSimulator, SimRigParams


def simulate_drop(rig_params: SimRigParams, rig_plant_si: TransferFunction,
                  chain_params: ChainParams, design_plant_si: TransferFunction,
                  mode: str = 'step', duration_s: float = 10.0, settle_s: float = 1.0,
                  label: str = '') -> DropTrace:
    """Run the chain on the rig: ``settle_s`` at rest (filter warm-up), then the drop.

    The trace runs ``duration_s`` from the drop instant (for a release: when the frame is let
    go, after ``drop.hold_s`` held at the angle). The controller is passive until the drop
    instant and takes its configured mode then: held by the crane, an active loop would wind
    its roll integral up against the crane and throw the frame over when let go.
    """
    rig = RigSimulator(rig_params, rig_plant_si)
    engaged = chain_params.controller
    chain = ControlChain(replace(chain_params, controller=replace(engaged, mode='passive')),
                         design_plant_si, rig.t_ns)
    steps = rig_params.steps_per_publish
    n_settle = int(round(settle_s * rig_params.publish_rate_hz))
    n_run = int(round(duration_s * rig_params.publish_rate_hz))
    rows: list[tuple[float, ...]] = []
    drop_value = float('nan')
    k = 0
    while len(rows) < n_run:
        if k == n_settle:
            drop_value = rig.start_drop(mode)
        k += 1
        rig.step(steps)
        if rig.drop_active and chain.controller.params is not engaged:
            chain.controller.swap(engaged, chain.controller.design)
        out = rig.outputs()
        chain.on_actuator(out.t_ns, out.piston_m, out.piston_speed_m_s)
        cmds = chain.on_lvdt('left', out.t_ns, out.lvdt_left_v)
        cmds += chain.on_lvdt('right', out.t_ns, out.lvdt_right_v)
        tick = chain.tick(out.t_ns)
        if tick is not None:
            cmds.append(tick)
        for cmd in cmds:
            rig.offer_command(cmd.speed_rad_s, out.t_ns)
        if rig.drop_active:
            est = chain.last_estimate
            rows.append((out.t_ns, out.roll_rad, est.roll_rad if est else math.nan,
                         chain.last_command.speed_rad_s, out.piston_m, out.motor_speed_rad_s,
                         max(out.p1_pa, out.p2_pa)))
    a = np.array(rows)
    t0 = float(rig.drop_start_ns or a[0, 0])
    return DropTrace(label or mode, (a[:, 0] - t0) / NS, a[:, 1], a[:, 2], a[:, 3], a[:, 4],
                     a[:, 5], a[:, 6], drop_value)
