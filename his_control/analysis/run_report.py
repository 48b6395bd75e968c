"""The main job's report, computed from its run folder: the manifest and the stages' bags.

A run folder of ``his_experiment`` holds ``run.yaml`` (:class:`RunManifest`: the rig, the
job's arguments and every stage with its bag) and ``bags/<stage>/``, one bag per stage that
moved the rig, recorded by ``mcap_recorder`` with the run's context (every node's parameters,
the model files they name). :func:`build_report` turns them into the report with the code
the offline tools use: the drop traces from the bags (:func:`drop_trace`; the drop instant as
``his_drop_report`` finds it on the real rig), the sweeps' FRF and fit again from their bags
(:mod:`his_control.analysis.fvi_bag`), then
:func:`his_control.analysis.experiment_report.write_report`. The job writes its report this
way at the end of a run, and ``his_experiment --report-only RUN`` writes the same one again
from the folder alone.

On the simulated rig the roll is the rig's own (``sim/truth``); on the hardware rig, which
has no truth, the roll is the measured one (``roll/measured``), the piston and motor speed
come from ``actuator/state``, and the estimate's error is against the measured roll.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from his_control import __version__
from his_control.analysis.drop_report import DropReportError, analyse
from his_control.analysis.experiment_report import DropRun, Identification, write_report
from his_control.analysis.fvi_bag import SweepBagError, sweep_from_bag, write_sweep
from his_control.analysis.output_dir import make_output_dir
from his_control.core.closed_loop import DropTrace
from his_control.core.errors import HisControlError
from his_control.core.units import NS, stamp_ns
from his_control.core.yaml_io import YamlError, load_yaml_file
from his_control.orchestration.description import RECORDED_TOPICS
from his_control.recording.bag_reader import (Bag, BagReadError, joint_field, parameters_at,
                                              read_bag)

MANIFEST = 'run.yaml'
RIGS = ('sim', 'hardware')
KINDS = ('fvi', 'drop')
#: Where the job keeps the stages' bags, and the sweeps' results computed from them.
BAGS = 'bags'
FVI_FROM_BAGS = 'fvi_from_bags'
#: The topics every stage records, per rig (relative names; the namespace of the graph).
#: The topics each rig's stages record (the graph description's).
TOPICS = RECORDED_TOPICS


class RunFolderError(HisControlError):
    """The run folder, its manifest or a stage's bag cannot be used; the reason says why."""


@dataclass
class Stage:
    """One stage that moves the rig, recorded into one bag.

    ``kind`` 'fvi' (``label`` 'open-loop' or a preset's closed loop) or 'drop' (``mode``
    step/release, ``label`` passive/moderate/aggressive); ``status`` 'recording', 'done' or
    'failed: <why>'; ``bag`` relative to the run folder.
    """

    name: str
    kind: str
    label: str
    bag: str
    status: str = 'recording'
    mode: str = ''
    preset: str = ''
    controller: str = ''
    duration_s: float = 0.0
    model: str = ''          # a sweep: the model file the node wrote (relative to the run)


@dataclass
class RunManifest:
    """``run.yaml``: what ran where, stage by stage."""

    rig: str
    version: str = __version__
    started_utc: str = ''
    args: dict[str, Any] = field(default_factory=dict)
    stages: list[Stage] = field(default_factory=list)

    def save(self, folder: Path) -> Path:
        """Write ``run.yaml`` whole (a temporary file renamed over it: never half written)."""
        path = folder / MANIFEST
        tmp = folder / f'.{MANIFEST}.tmp'
        doc = {'his_experiment': {'rig': self.rig, 'version': self.version,
                                  'started_utc': self.started_utc, 'args': self.args},
               'stages': [asdict(s) for s in self.stages]}
        tmp.write_text(yaml.safe_dump(doc, sort_keys=False))
        os.replace(tmp, path)
        return path

    def new_stage(self, kind: str, label: str, **fields: Any) -> Stage:
        """A stage appended under a name not used before in this run (a stage run again
        gets ``_2``, ``_3``, ...: its earlier bag is kept)."""
        base = re.sub(r'[^a-z0-9]+', '_', f'{kind}_{fields.get("mode", "")}_{label}'.lower())
        base = re.sub(r'_+', '_', base).strip('_')
        used = {s.name for s in self.stages}
        name, n = base, 2
        while name in used:
            name, n = f'{base}_{n}', n + 1
        stage = Stage(name, kind, label, f'{BAGS}/{len(self.stages) + 1:02d}_{name}', **fields)
        self.stages.append(stage)
        return stage

    def latest(self) -> list[Stage]:
        """The stages a report is made of: of each (kind, mode, label) the last one done,
        in the order they first ran."""
        order: dict[tuple[str, str, str], Stage] = {}
        for s in self.stages:
            if s.status == 'done':
                key = (s.kind, s.mode, s.label)
                if key in order:
                    del order[key]
                order[key] = s
        return sorted(order.values(), key=lambda s: self.stages.index(s))


def load_manifest(folder: Path) -> RunManifest:
    """The run folder's manifest; RunFolderError (one line) when it is missing or damaged."""
    path = folder / MANIFEST
    if not path.is_file():
        raise RunFolderError(f'{folder}: no {MANIFEST}: not a his_experiment run folder')
    try:
        doc = load_yaml_file(path)
        head = doc['his_experiment']
        rig = str(head['rig'])
        if rig not in RIGS:
            raise ValueError(f'rig {rig!r} is not one of {", ".join(RIGS)}')
        stages = []
        for raw in doc.get('stages') or []:
            stage = Stage(**{k: raw[k] for k in raw})
            if stage.kind not in KINDS:
                raise ValueError(f'stage {stage.name}: kind {stage.kind!r}')
            if Path(stage.bag).is_absolute() or '..' in Path(stage.bag).parts:
                raise ValueError(f'stage {stage.name}: bag {stage.bag!r} is not inside the '
                                 'run folder')
            stages.append(stage)
        return RunManifest(rig, str(head.get('version', '')), str(head.get('started_utc', '')),
                           dict(head.get('args') or {}), stages)
    except (YamlError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise RunFolderError(f'{path}: not a run manifest: {exc}') from None


# --- drop traces from bags ---------------------------------------------------------------

Rows = list[tuple[float, ...]]


def _rows(bag: Bag, topic: str, row: Callable[[Any], tuple[float, ...] | None]) -> Rows:
    """(header stamp ns, values...) of every message of ``topic`` that gives a row."""
    out: Rows = []
    for _, msg in bag.decoded(topic):
        values = row(msg)
        if values is not None and all(v is not None for v in values):
            out.append((float(stamp_ns(msg.header.stamp)), *values))
    return out


def _on(t: np.ndarray, rows: Rows, col: int) -> np.ndarray:
    """Column ``col`` of ``rows`` at the times ``t`` (linear; NaN outside: a gap stays one)."""
    if not rows:
        return np.full(t.size, math.nan)
    a = np.array(rows, dtype=float)
    order = np.argsort(a[:, 0], kind='stable')
    return np.interp(t, a[order, 0], a[order, col], left=math.nan, right=math.nan)


def _truth_row(msg: Any) -> tuple[float, ...] | None:
    values = (joint_field(msg, 'roll', 'position'), joint_field(msg, 'his_piston', 'position'),
              joint_field(msg, 'his_motor', 'velocity'), joint_field(msg, 'drop', 'position'))
    return None if any(v is None for v in values) else tuple(float(v) for v in values
                                                             if v is not None)


def _estimate_row(msg: Any) -> tuple[float, ...] | None:
    roll, valid = joint_field(msg, 'roll', 'position'), joint_field(msg, 'estimate_valid',
                                                                    'position')
    return None if roll is None or valid is None else (roll, valid)


def _speed_row(msg: Any) -> tuple[float, ...] | None:
    v = joint_field(msg, 'his_motor', 'velocity')
    return None if v is None else (v,)


def _actuator_row(msg: Any) -> tuple[float, ...] | None:
    x, v = joint_field(msg, 'his_piston', 'position'), joint_field(msg, 'his_motor', 'velocity')
    return None if x is None or v is None else (x, v)


@dataclass
class DropRows:
    """The rows of one drop test, as a bag or a live subscriber has them: (stamp ns, ...)."""

    roll: Rows            # (t, roll rad[, piston m, motor speed rad/s, drop flag]) sim/truth
    estimate: Rows        # (t, roll rad, valid)
    command: Rows         # (t, motor speed command rad/s)
    p1: Rows              # (t, Pa)
    p2: Rows
    actuator: Rows = field(default_factory=list)   # (t, piston m, motor speed rad/s)


def sim_drop_start(rows: DropRows) -> float | None:
    """The drop instant sim/truth marks (the first sample with its ``drop`` flag), or None."""
    return next((r[0] for r in rows.roll if r[4] > 0.5), None)


def trace_of(rows: DropRows, label: str, mode: str, t0_ns: float, duration_s: float | None,
             truth: bool) -> DropTrace:
    """The trace from ``t0_ns`` for ``duration_s`` (None: to the end) on the roll's times.

    ``truth``: the roll rows are sim/truth's (roll, piston, motor speed, flag); else the
    measured roll, with the piston (from where it was at the drop) and the motor speed from
    ``rows.actuator``. The estimate where it was valid, the command and the larger circuit
    pressure on the same times; a stretch with no sample of a signal is NaN there.
    """
    a = np.array(rows.roll, dtype=float).reshape(len(rows.roll), -1)
    keep = a[:, 0] >= t0_ns if truth else a[:, 0] > t0_ns
    if duration_s is not None:
        keep &= a[:, 0] <= t0_ns + duration_s * NS
    t, roll = a[keep, 0], a[keep, 1]
    if t.size < 2:
        raise RunFolderError(f'{label} {mode} drop: the record ends at the drop')
    if truth:
        piston, speed = a[keep, 2], a[keep, 3]
    else:
        piston = _on(t, rows.actuator, 1)
        if math.isfinite(piston[0]):
            piston = piston - piston[0]
        speed = _on(t, rows.actuator, 2)
    est = np.where(_on(t, rows.estimate, 2) > 0.5, _on(t, rows.estimate, 1), math.nan)
    pressure = np.fmax(_on(t, rows.p1, 1), _on(t, rows.p2, 1))
    drop_value = float(roll[0]) if mode == 'release' else math.nan
    return DropTrace(label, (t - t0_ns) / NS, roll, est, _on(t, rows.command, 1), piston, speed,
                     pressure, drop_value)


def bag_rows(bag: Bag, rig: str) -> DropRows:
    """The rows of a drop test's bag (the roll from sim/truth on the simulated rig, from
    roll/measured on the hardware rig, which has no truth)."""
    def pressure(m: Any) -> tuple[float, ...]:
        return (float(m.fluid_pressure),)
    if rig == 'sim':
        roll = _rows(bag, 'sim/truth', _truth_row)
    else:
        roll = _rows(bag, 'roll/measured', lambda m: (float(m.vector.x),))
    return DropRows(roll, _rows(bag, 'roll/estimate', _estimate_row),
                    _rows(bag, 'actuator/speed_cmd', _speed_row),
                    _rows(bag, 'his/pressure/p1', pressure),
                    _rows(bag, 'his/pressure/p2', pressure),
                    [] if rig == 'sim' else _rows(bag, 'actuator/state', _actuator_row))


def drop_trace(bag: Bag, stage: Stage, rig: str) -> DropTrace:
    """The drop test of ``stage`` in ``bag``: ``stage.duration_s`` from the drop instant.

    Simulated rig: the instant ``sim/truth`` marks (its ``drop`` joint). Hardware: the
    instant :func:`his_drop_report <his_control.analysis.drop_report.analyse>` finds in the
    measured roll. Then :func:`trace_of`.
    """
    rows = bag_rows(bag, rig)
    if rig == 'sim':
        t0 = sim_drop_start(rows)
        if t0 is None:
            raise RunFolderError(f'{bag.path}: sim/truth never marks the drop')
    else:
        try:
            t0 = float(analyse(bag).drop_ns)
        except DropReportError as exc:
            raise RunFolderError(str(exc)) from None
    return trace_of(rows, stage.label, stage.mode, t0, stage.duration_s, rig == 'sim')


# --- the report ----------------------------------------------------------------------------

def _bag(folder: Path, stage: Stage) -> Bag:
    try:
        bag = read_bag(folder / stage.bag)
    except BagReadError as exc:
        raise RunFolderError(f'stage {stage.name}: {exc}') from None
    return bag


def build_report(folder: Path, out: Path) -> Path:
    """The report of the run in ``folder`` from its manifest and bags, written into ``out``
    (new or empty; the job's own run folder at the end of a run); README.md's path."""
    manifest = load_manifest(folder)
    stages = manifest.latest()
    if not stages:
        raise RunFolderError(f'{folder}: no stage finished: nothing to report')
    out = make_output_dir(out) if out != folder else out
    runs: list[DropRun] = []
    ident = Identification()
    notes: list[str] = []
    for stage in stages:
        bag = _bag(folder, stage)
        if bag.damage:
            notes.append(f'stage {stage.name}: {len(bag.damage)} damaged place(s) in its bag '
                         f'({bag.damage[0]})')
        try:
            if stage.kind == 'drop':
                runs.append(DropRun(stage.mode, drop_trace(bag, stage, manifest.rig)))
                continue
            res = write_sweep(sweep_from_bag(bag), out / FVI_FROM_BAGS / stage.name)
        except (SweepBagError, BagReadError) as exc:
            raise RunFolderError(f'stage {stage.name}: {exc}') from None
        if stage.label == 'open-loop':
            if res.model is None:
                raise RunFolderError(f'stage {stage.name}: the sweep in its bag gives no '
                                     f'model: {res.refused}')
            ident.open_loop, ident.model = res.folder, res.model
            # The design as the run had it: the controller's and estimator's parameters
            # recorded with the sweep.
            ident.node_params = {node: parameters_at(bag, f'/{node}')
                                 for node in ('lqr_controller', 'roll_estimator')}
        elif res.model is not None:
            ident.closed_loop[stage.preset] = res.folder
        else:
            notes.append(f'stage {stage.name}: no closed-loop model: {res.refused}')
    path = write_report(out, runs, ident, manifest.rig)
    # What the report is made of: of each stage that ran more than once, the newest.
    lines = ['', '## Recordings', '', 'The stages this report is made of, each with its bag '
             f'(relative to the run folder, {MANIFEST} lists every stage that ran):', '']
    lines += [f'- {stage.name}: `{stage.bag}`' for stage in stages]
    if notes:
        lines += ['', '## Notes on the recordings', ''] + [f'- {n}' for n in notes]
    with open(path, 'a') as f:
        f.write('\n'.join(lines) + '\n')
    return path
