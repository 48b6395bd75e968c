"""A sweep's FRF again from its recording: the bag alone, the sweep's own estimator.

A bag recorded while ``fvi_sweep`` ran holds what the sweep used: its parameters (the bag's
context and ``/parameter_events``), the plan it ran and the instant it started (the values
``plan`` and ``plan_start_ns`` of ``fvi/progress``; with ranging and refinement the plan
grows stage by stage, so the last one counts), the roll measurement and the moment (the
topics its parameters name). From them :func:`sweep_from_bag` estimates every segment whose
window the sweep measured with :func:`his_control.core.fvi.estimate_segment`, the function the
node's session calls, on the same stamped samples; :func:`write_sweep` fits and writes the
result folder with :func:`his_control.analysis.fvi_report.write_results`. So the model from a
bag is the model the node wrote, when the bag holds every sample the node heard.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from his_control.analysis.fvi_report import NODE_ONLY, Results, write_results
from his_control.core.errors import ConfigError, HisControlError, SampleError
from his_control.core.fvi import (ExcitationPlan, FrfPoint, FviParams, Signal,
                                  estimate_segment, plan_from_json, plan_to_json)
from his_control.core.model_io import PlantModel, load_model, model_from_text
from his_control.core.params import flat_fields, from_flat
from his_control.core.units import stamp_ns
from his_control.recording.bag_reader import Bag, BagDecodeError, joint_field, parameters_at
from his_control.resources import config_path

NODE = '/fvi_sweep'
PROGRESS = 'fvi/progress'


class SweepBagError(HisControlError):
    """The bag does not hold a sweep that can be analysed (the reason says what is missing)."""


@dataclass
class BagSweep:
    """What a recorded sweep gives: its parameters, plan, points and how it ended."""

    params: FviParams
    node_only: dict[str, Any]
    plan: ExcitationPlan
    plan_start_ns: int
    points: list[FrfPoint]
    state: str           # the sweep's last recorded state: done, aborted, running...
    reason: str          # why it aborted ('' if it did not)
    lost: list[str]      # segments that gave no point, and why
    reference: PlantModel | None


def _progress(bag: Bag) -> list[tuple[int, dict[str, str]]]:
    out = []
    for log_ns, msg in bag.decoded(PROGRESS):
        out.append((log_ns, {kv.key: kv.value for kv in msg.values}))
    return out


def _split_params(values: dict[str, Any]) -> tuple[FviParams, dict[str, Any]]:
    known = flat_fields(FviParams)
    node_only = {k: v for k, v in values.items() if k in NODE_ONLY}
    try:
        params = from_flat(FviParams, {k: v for k, v in values.items() if k in known})
    except HisControlError as exc:
        raise SweepBagError(f'the sweep\'s recorded parameters do not load: {exc}') from None
    return params, node_only


def _roll_signal(bag: Bag, topic: str, roll_type: str, joint: str) -> Signal:
    sig = Signal('sampled')
    for _, msg in bag.decoded(topic):
        if roll_type == 'joint_state':
            v = joint_field(msg, joint, 'position')
        else:
            v = float(msg.vector.x)
        if v is not None and math.isfinite(v):
            sig.add(stamp_ns(msg.header.stamp), v)
    return sig


def _moment_signal(bag: Bag, params: FviParams, node_only: dict[str, Any]) -> Signal:
    if params.input_source == 'commanded':
        sig = Signal('held')
        for _, msg in bag.decoded('disturbance/roll_moment'):
            sig.add(stamp_ns(msg.header.stamp), float(msg.wrench.torque.x))
        return sig
    sig = Signal('sampled' if params.input_sampling == 'point' else 'hold_before')
    joint = str(node_only.get('input_joint', 'roll_actuator'))
    for _, msg in bag.decoded(str(node_only.get('input_topic', 'sim/truth'))):
        v = joint_field(msg, joint, 'effort')
        if v is not None and math.isfinite(v):
            sig.add(stamp_ns(msg.header.stamp), v)
    return sig


def _reference(bag: Bag, name: str) -> PlantModel | None:
    if not name:
        return None
    text = bag.context.models.get(name)
    try:
        if text is not None:
            return model_from_text(text, f'{bag.path}: model {name}')
        return load_model(config_path(name))
    except (HisControlError, OSError):
        return None


def sweep_from_bag(bag: Bag) -> BagSweep:
    """The sweep recorded in ``bag`` (module doc); SweepBagError says what is missing."""
    try:
        progress = _progress(bag)
    except BagDecodeError as exc:
        raise SweepBagError(str(exc)) from None
    started = [(t, v) for t, v in progress if v.get('plan') and v.get('plan_start_ns')]
    if not started:
        raise SweepBagError(f'{bag.path}: no {PROGRESS} message with the plan and its start '
                            '(the sweep never started, or a recording without fvi/progress)')
    # The plan grows stage by stage (ranging's probe, the sweep, refinements), each one the
    # last's segments first, from one start: the last plan holds every segment that ran.
    t_start = started[0][0]
    last_plan = started[-1][1]
    try:
        plan = plan_from_json(last_plan['plan'])
        plan_start = int(last_plan['plan_start_ns'])
        if any(int(v['plan_start_ns']) != plan_start for _, v in started):
            raise ValueError('the plan\'s start instant changed during the sweep')
    except (ConfigError, ValueError) as exc:
        raise SweepBagError(f'{bag.path}: {PROGRESS}: {exc}') from None
    values = parameters_at(bag, NODE, t_start)
    if not values:
        raise SweepBagError(f'{bag.path}: the bag holds no parameters of {NODE}')
    params, node_only = _split_params(values)
    last = progress[-1][1]
    state, reason = last.get('state', ''), last.get('reason', '')
    # The node estimates a segment only while it runs: after an abort, only segments whose
    # window ended before it (the first progress that says aborting) count.
    end_ns: float = math.inf
    for t, v in progress:
        if v.get('state') in ('aborting', 'aborted'):
            end_ns = t
            break
    try:
        roll = _roll_signal(bag, str(node_only.get('roll_topic', 'roll/measured')),
                            str(node_only.get('roll_type', 'vector3')),
                            str(node_only.get('roll_joint', 'roll')))
        moment = _moment_signal(bag, params, node_only)
    except BagDecodeError as exc:
        raise SweepBagError(str(exc)) from None
    points: list[FrfPoint] = []
    lost: list[str] = []
    for seg in plan.segments:
        w1 = plan_start + seg.window_end_ns
        if w1 > end_ns or not roll.t_ns or not moment.t_ns or roll.t_ns[-1] < w1 or \
                moment.t_ns[-1] < w1:
            lost.append(f'segment {seg.index + 1}: not measured to the end of its window')
            continue
        try:
            points.extend(estimate_segment(seg, plan_start, moment, roll))
        except SampleError as exc:
            lost.append(f'segment {seg.index + 1} lost: {exc}')
    return BagSweep(params, node_only, plan, plan_start, points, state, reason, lost,
                    _reference(bag, params.reference_model))


def write_sweep(sweep: BagSweep, folder: str | Path) -> Results:
    """Fit the sweep's points and write its result folder (a new one, never overwritten)."""
    note = ''
    if sweep.state != 'done':
        note = f'the sweep did not finish ({sweep.state}): {sweep.reason}'
    if sweep.lost:
        note = '; '.join(filter(None, [note, *sweep.lost]))
    res = write_results(folder, sweep.points, sweep.params, sweep.reference, note=note,
                        node_only=sweep.node_only)
    (res.folder / 'plan.json').write_text(json.dumps(
        {'plan_start_ns': sweep.plan_start_ns, 'plan': json.loads(plan_to_json(sweep.plan))},
        indent=1))
    return res
