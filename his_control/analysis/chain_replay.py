"""Offline replay of a recorded run through the same chain the nodes run, without ROS.

:func:`replay_chain` reads a bag's raw LVDT voltages (``lvdt/left/raw``, ``lvdt/right/raw``,
``vector.x`` in V) and actuator states (``actuator/state``: ``his_piston`` position m and
velocity m/s) in log-time order, feeds them through
:class:`his_control.core.closed_loop.ControlChain` (LVDT checks, Kalman estimator, LQR: the
nodes' core objects) and compares what it computes with what the graph recorded:

- the roll estimate (rad) against ``roll/estimate`` ('roll' position), matched by stamp (the
  measurement time: the same on both sides);
- the motor speed command (rad/s) against ``actuator/speed_cmd`` ('his_motor' velocity),
  matched by stamp: a recorded command is stamped when the controller issued it, which in
  lockstep is the time of the estimate it answers; commands with no offline estimate at their
  stamp (the watchdog's) are left out and counted.

The parameters are the ones stored in the bag (the recorder fetches every node's parameters
into the bag context) and the model file stored with them; for a node missing there, its
file in ``config/`` (:func:`his_control.core.params.load_node_yaml`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from his_control.core.closed_loop import ChainParams, ControlChain
from his_control.core.controller import LqrControllerParams
from his_control.core.errors import HisControlError
from his_control.core.estimation import RollEstimate, RollEstimatorParams
from his_control.core.lqr import design_lqr
from his_control.core.lti import FloatArray, TransferFunction
from his_control.core.lvdt.params import LvdtDriverParams
from his_control.core.model_io import load_model, model_from_text
from his_control.core.params import flat_fields, from_flat
from his_control.core.rig_description import load_node_config
from his_control.recording.bag_reader import Bag, BagDecodeError, joint_field, parameter_changes
from his_control.resources import config_path
from his_control.core.units import NS, stamp_ns

#: Topics a replay reads (inputs, then the recorded outputs it is compared with).
TOPICS = ('lvdt/left/raw', 'lvdt/right/raw', 'actuator/state', 'roll/estimate',
          'actuator/speed_cmd', '/parameter_events')
#: node name -> config file of the nodes of the chain
_NODE_FILES = {'lvdt_left': 'lvdt_driver.yaml', 'lvdt_right': 'lvdt_driver.yaml',
               'roll_estimator': 'roll_estimator.yaml', 'lqr_controller': 'lqr_controller.yaml'}


class ChainReplayError(HisControlError):
    """A bag holds nothing to replay through the chain; the message says why."""


@dataclass(frozen=True)
class Difference:
    """Offline minus recorded, over the samples matched by stamp (units of the signal)."""

    matched: int
    unmatched: int
    rms: float
    max_abs: float

    @staticmethod
    def of(offline: Mapping[int, float], recorded: list[tuple[int, float]],
           from_ns: int = 0) -> Difference:
        """Match ``recorded`` (stamp ns, value) to ``offline`` {stamp ns: value}, t >= from_ns."""
        recorded = [(t, v) for t, v in recorded if t >= from_ns]
        diffs = [offline[t] - v for t, v in recorded if t in offline]
        if not diffs:
            return Difference(0, len(recorded), math.nan, math.nan)
        d = np.asarray(diffs, dtype=float)
        return Difference(d.size, len(recorded) - d.size, float(np.sqrt(np.mean(d ** 2))),
                          float(np.max(np.abs(d))))


@dataclass
class ChainReplay:
    """What the offline chain computed from a bag, and how it compares with the recording.

    ``t_ns`` (n,) the stamps of the offline estimates, ``roll_estimate_rad`` (n,) their roll,
    ``valid`` (n,) their validity, ``command_rad_s`` (n,) the command each produced.
    ``source`` says where the parameters came from; ``damage`` holds one line per damaged
    place of the bag (the replay then covers what could be read).
    """

    t_ns: np.ndarray
    roll_estimate_rad: FloatArray
    valid: np.ndarray
    command_rad_s: FloatArray
    estimate: Difference
    estimate_valid: Difference
    command: Difference
    source: str
    inputs: int
    damage: list[str] = field(default_factory=list)

    def summary(self) -> str:
        """One line: the differences (estimate rad, command rad/s) and where they came from."""
        e, c = self.estimate_valid, self.command
        return (f'{self.inputs} inputs, {len(self.t_ns)} estimates; roll estimate vs recorded '
                f'(valid, {e.matched} matched): RMS {e.rms:.3g} rad, max {e.max_abs:.3g} rad; '
                f'command ({c.matched} matched, {c.unmatched} not): RMS {c.rms:.3g} rad/s, '
                f'max {c.max_abs:.3g} rad/s; parameters from {self.source}')


def _section(values: Mapping[str, Any], cls: type[Any]) -> dict[str, Any]:
    """The names of ``values`` that ``cls`` knows (a node also has use_sim_time etc.)."""
    known = flat_fields(cls)
    return {k: v for k, v in values.items() if k in known}


def chain_params_of(bag: Bag) -> tuple[ChainParams, TransferFunction, str]:
    """Chain parameters and the design plant (SI) the bag was recorded with; and their source.

    Each node's parameters come from the bag when stored there, else from its config file;
    the plant from the model text stored in the bag, else the config folder.
    """
    stored = bag.context.node_parameters
    sources: list[str] = []
    flat: dict[str, dict[str, Any]] = {}
    for node, filename in _NODE_FILES.items():
        values = stored.get('/' + node) or stored.get(node)
        if values:
            sources.append('bag')
            flat[node] = dict(values)
        else:
            sources.append(f'config/{filename}')
            flat[node] = load_node_config(config_path(filename), node)
    params = ChainParams(
        lvdt_left=from_flat(LvdtDriverParams, {**_section(flat['lvdt_left'], LvdtDriverParams),
                                               'side': 'left'}),
        lvdt_right=from_flat(LvdtDriverParams, {**_section(flat['lvdt_right'],
                                                           LvdtDriverParams), 'side': 'right'}),
        estimator=from_flat(RollEstimatorParams,
                            _section(flat['roll_estimator'], RollEstimatorParams)),
        controller=from_flat(LqrControllerParams,
                             _section(flat['lqr_controller'], LqrControllerParams)))
    model_file = params.estimator.model_file
    text = bag.context.models.get(str(model_file))
    if text is not None:
        plant = model_from_text(text, f'{bag.path}: model {model_file}')
        model_source = 'model in the bag'
    else:
        plant = load_model(config_path(model_file))
        model_source = f'config/{model_file}'
    where = sorted(set(sources))
    return params, plant.si(), f'{" and ".join(where)}, {model_source}'


def _stamp(msg: Any) -> int:
    return stamp_ns(msg.header.stamp)


def _apply(chain: ControlChain, changed: dict[str, Any], plant: TransferFunction) -> None:
    """A recorded parameter change of the controller, as the node takes it: the new
    parameters and, when the design changed, the gains designed again."""
    if not changed:
        return
    ctrl = chain.controller
    try:
        params = from_flat(LqrControllerParams, changed, base=ctrl.params)
        design = design_lqr(plant, params.design) if params.design != ctrl.params.design \
            else ctrl.design
        ctrl.swap(params, design)
    except HisControlError:
        return                      # the node refused it too


def replay_chain(bag: Bag, chain_params: ChainParams | None = None,
                 design_plant_si: TransferFunction | None = None,
                 settle_s: float = 1.0) -> ChainReplay:
    """Feed the bag's LVDT voltages and actuator states through :class:`ControlChain`.

    The comparison starts ``settle_s`` seconds after the bag's first input: the offline filter
    starts there from its prior, the recorded one had started earlier (or saw the first
    samples at another time), and the two agree once the start-up transient has decayed.

    ``chain_params`` and ``design_plant_si`` default to those of the bag
    (:func:`chain_params_of`). After each actuator state (one per rig sample) the nodes'
    timers run (:meth:`ControlChain.tick` at that stamp). ChainReplayError if the bag holds
    no LVDT sample.
    """
    source = 'the caller'
    if chain_params is None or design_plant_si is None:
        stored, plant, source = chain_params_of(bag)
        chain_params = chain_params or stored
        design_plant_si = design_plant_si or plant
    damage = [str(d) for d in bag.damage]
    wanted = {'/' + t: t for t in TOPICS[:3]}
    inputs: list[tuple[int, str, Any]] = []
    broken: set[str] = set()
    for m in bag.messages:                  # in file order: the recorder's order of reception
        topic = wanted.get('/' + m.topic.lstrip('/'))
        if topic is None or topic in broken:
            continue
        try:
            inputs.append((m.log_time_ns, topic, bag.decode(m)))
        except BagDecodeError as exc:
            damage.append(str(exc))
            broken.add(topic)
    if not any(t.startswith('lvdt/') for _, t, _ in inputs):
        raise ChainReplayError(f'{bag.path}: no lvdt/left/raw or lvdt/right/raw messages: '
                               'nothing to replay')
    inputs.sort(key=lambda r: r[0])         # stable: same log time keeps reception order
    chain = ControlChain(chain_params, design_plant_si, inputs[0][0])
    # The controller's parameters as they changed while recording (mode, preset...), applied
    # at their log times: only when the parameters are the bag's own.
    changes = parameter_changes(bag, '/lqr_controller') if 'bag' in source else []
    known = flat_fields(LqrControllerParams)
    from_ns = _stamp(inputs[0][2]) + int(settle_s * NS)
    estimates: dict[int, RollEstimate] = {}
    commands: dict[int, float] = {}

    def seen(before: RollEstimate | None) -> None:
        est = chain.last_estimate
        if est is not None and est is not before:
            estimates[est.t_ns] = est
            commands[est.t_ns] = chain.last_command.speed_rad_s

    for log_ns, topic, msg in inputs:
        while changes and changes[0][0] <= log_ns:
            _, changed, _ = changes.pop(0)
            _apply(chain, {k: v for k, v in changed.items() if k in known}, design_plant_si)
        t_ns = _stamp(msg)
        before = chain.last_estimate
        if topic == 'actuator/state':
            piston = joint_field(msg, 'his_piston', 'position')
            speed = joint_field(msg, 'his_piston', 'velocity')
            if piston is None or not math.isfinite(piston):
                continue
            try:
                chain.on_actuator(t_ns, piston, speed)  # type: ignore[arg-type]
            except HisControlError:
                continue                        # the node refuses it too (logs, skips)
            chain.tick(t_ns)
        else:
            try:
                chain.on_lvdt(topic.split('/')[1], t_ns, float(msg.vector.x))
            except HisControlError:
                continue
        seen(before)
    stamps = np.array(sorted(estimates), dtype=np.int64)
    roll = np.array([estimates[t].roll_rad for t in stamps], dtype=float)
    valid = np.array([estimates[t].valid for t in stamps], dtype=bool)
    cmd = np.array([commands[t] for t in stamps], dtype=float)
    recorded_est: list[tuple[int, float]] = []
    recorded_valid: list[tuple[int, float]] = []
    for m in bag.on(bag.topic_name('roll/estimate') or 'roll/estimate'):
        msg = bag.decode(m)
        roll_rec = joint_field(msg, 'roll', 'position')
        ok = joint_field(msg, 'estimate_valid', 'position')
        if roll_rec is None:
            continue
        recorded_est.append((_stamp(msg), roll_rec))
        if ok is not None and ok > 0.5:
            recorded_valid.append((_stamp(msg), roll_rec))
    recorded_cmd: list[tuple[int, float]] = []
    for m in bag.on(bag.topic_name('actuator/speed_cmd') or 'actuator/speed_cmd'):
        msg = bag.decode(m)
        speed_rec = joint_field(msg, 'his_motor', 'velocity')
        if speed_rec is not None:
            recorded_cmd.append((_stamp(msg), speed_rec))
    offline_roll = {int(t): float(r) for t, r in zip(stamps, roll)}
    offline_valid = {int(t): float(r) for t, r, v in zip(stamps, roll, valid) if v}
    offline_cmd = dict(zip(map(int, stamps), map(float, cmd)))
    return ChainReplay(stamps, roll, valid, cmd,
                       Difference.of(offline_roll, recorded_est, from_ns),
                       Difference.of(offline_valid, recorded_valid, from_ns),
                       Difference.of(offline_cmd, recorded_cmd, from_ns), source,
                       len(inputs), damage)
