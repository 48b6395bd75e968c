"""An FVI sweep run on the simulated rig, no ROS: for tests and benchmarks.

The rig holds each moment the session commands; the session is fed the roll the lvdt driver
would compute from the two simulated LVDT voltages (or the rig's true roll).
"""
from __future__ import annotations

from typing import Callable

from his_control.core.units import NS
from his_control.core.errors import ConfigError, SampleError
from his_control.core.fvi import FviSession
from his_control.core.lvdt.geometry import roll_from_displacements
from his_control.sim.lvdt_sensor import LvdtSimParams
from his_control.sim.rig import RigOutputs, RigSimulator


def measured_roll(out: RigOutputs, lvdt: LvdtSimParams) -> float | None:
    """Roll (rad) from the two simulated LVDT voltages, as the lvdt driver would compute it.

    ``z = (v - offset) / sensitivity`` per side, then ``asin((z_l - z_r) / 2a)``; None when a
    sensor gave no usable sample.
    """
    if out.lvdt_left_v is None or out.lvdt_right_v is None:
        return None
    zl = (out.lvdt_left_v - lvdt.offset_v) / lvdt.sensitivity_v_per_m
    zr = (out.lvdt_right_v - lvdt.offset_v) / lvdt.sensitivity_v_per_m
    try:
        return roll_from_displacements(zl, zr, lvdt.lever_arm_m)
    except SampleError:
        return None


def run_on_rig(session: FviSession, rig: RigSimulator, max_rig_s: float | None = None,
               truth: bool = False, observer: Callable[[RigOutputs], None] | None = None,
               tail_s: float = 0.0) -> float:
    """Run ``session`` to its end on ``rig``; returns the rig time it took (s).

    The moment is offered every ``physics_rate / publish_rate`` physics steps and held by the
    rig; the roll (from the LVDT voltages, or the true roll with ``truth``) is fed at the rig's
    publish rate, and every sample goes to ``observer``. After the end the loop goes on for
    ``tail_s`` (commands zero). ``max_rig_s`` (default: plan length + start timeout + 60 s,
    the plan as it grows stage by stage) bounds the run: ConfigError beyond it.
    """
    p = rig.params
    ratio = p.physics_rate_hz / session.params.publish_rate_hz
    cmd_every = int(round(ratio))
    if cmd_every < 1 or abs(ratio - cmd_every) > 1e-9:
        raise ConfigError(f'publish_rate_hz={session.params.publish_rate_hz} must divide the '
                          f'rig physics_rate_hz={p.physics_rate_hz}')
    sample_every = p.steps_per_publish

    def limit() -> float:
        if max_rig_s is not None:
            return max_rig_s
        return session.plan.duration_ns / NS + session.params.start_timeout_s + 60.0

    t_begin = rig.t_ns
    t_end: int | None = None
    elapsed = 0.0
    session.start(rig.t_ns)
    session.set_subscribers(1)      # the simulated rig listens from the start
    k = 0
    while t_end is None or rig.t_ns < t_end:
        if k % cmd_every == 0:
            rig.offer_disturbance(session.command(rig.t_ns), rig.t_ns)
        rig.step()
        k += 1
        if k % sample_every == 0:
            out = rig.outputs()
            roll = out.roll_rad if truth else measured_roll(out, p.lvdt)
            if roll is not None:
                session.on_roll(out.t_ns, roll)
            if observer is not None:
                observer(out)
        if t_end is None and session.finished:
            t_end = rig.t_ns + int(round(tail_s * NS))
            elapsed = (rig.t_ns - t_begin) / NS
        if t_end is None and k % sample_every == 0 and (rig.t_ns - t_begin) / NS > limit():
            raise ConfigError(f'the sweep did not finish within {limit():.0f} s of rig time '
                              f'(state {session.state})')
    return elapsed
