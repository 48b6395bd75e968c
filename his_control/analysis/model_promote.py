"""``his_model_promote``: make an identified model the one the estimator and controller use.

::

    his_model_promote RUN/fvi/20261220_232736/model.yaml     # or the FVI folder, or RUN
    his_model_promote model.yaml --config /path/to/config --dry-run

Given a model file (an FVI result folder's ``model.yaml``, that folder, or a his_experiment
run folder, whose open-loop model is the one its ``results.json`` names as identified), it

1. checks the model: it loads (:func:`his_control.core.model_io.load_model`), it is stable,
   and the estimator and the controller can be built on it with the config folder's
   parameters (the Kalman filter; the LQR design of the configured preset);
2. copies it into the config folder's ``models/`` as ``<name>_v<N>.yaml`` (``identified_v1``,
   ``identified_v2``, ...: the next number after the highest there, never over a file), with
   its provenance as a ``provenance:`` mapping (source path, sha256 of the source bytes, UTC
   date, the package version, the fit's summary when the model has one; an earlier
   provenance of a promoted source under ``previous``) and a comment header;
3. backs up ``roll_estimator.yaml`` and ``lqr_controller.yaml`` as ``<file>.bak_<N>`` (the
   first free N, never over a file) and sets their ``model_file:`` line to the relative path
   ``models/<name>_v<N>.yaml``, editing that one line only (its comment and every other line
   kept); a file with no ``model_file:`` line, or more than one, is refused.

The nodes resolve a relative ``model_file`` as :func:`his_control.resources.config_path`
does: against the working folder, then ``config/`` of each share folder
(``$HIS_CONTROL_SHARE``, the ament prefixes, the interpreter's prefix, the source tree). The
default config folder is the source tree's ``config/`` (an editable install or a checkout),
found last there; for another folder the tool says how the nodes will find the model.

Everything is checked before anything is written: a model that does not load or is unstable,
a config folder without the two files, a ``model_file:`` line not found exactly once, or a
folder or file that cannot be written is refused with one line on stderr and exit code 2.
``--dry-run`` prints what would be done and writes nothing.
"""
from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import math
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import yaml

from his_control import __version__
from his_control.analysis.lqr_design import TO_PAPER
from his_control.analysis.run_report import FVI_FROM_BAGS, MANIFEST, RunFolderError, load_manifest
from his_control.core.controller import LqrControllerParams
from his_control.core.errors import ConfigError, HisControlError
from his_control.core.estimation import RollEstimator, RollEstimatorParams
from his_control.core.lqr import design_lqr
from his_control.core.lti import TransferFunction
from his_control.core.model_io import PlantModel, load_model, model_from_text
from his_control.core.params import flat_fields, from_flat, load_node_yaml
from his_control.core.rig_description import RIG_FILE, load_rig, rig_defaults
from his_control.core.yaml_io import YamlError, load_yaml_text
from his_control.resources import config_path, share_dirs

#: The nodes that load the model, and their parameter files in the config folder.
NODE_FILES = {'roll_estimator': 'roll_estimator.yaml', 'lqr_controller': 'lqr_controller.yaml'}
#: The model file's key in those files.
KEY = 'model_file'
#: A ``model_file: value  # comment`` line (the value plain or quoted).
_LINE = re.compile(r'^(?P<lead>[ \t]*model_file:)(?P<gap>[ \t]+)'
                   r'(?P<value>"[^"]*"|\'[^\']*\'|[^\s#]+)(?P<pad>[ \t]*)(?P<rest>#.*)?$')
#: Keys of an FVI model file that summarise its fit (``provenance.fit``).
FIT_KEYS = ('fit_rms_rel_error', 'fit_max_rel_error', 'fit_chi2_reduced', 'fit_points',
            'fit_orders', 'fit_converged', 'natural_frequencies_hz', 'damping', 'dc_gain',
            'excitation', 'band_hz')
#: A model's name: what the versioned file names start with.
_NAME = re.compile(r'^[A-Za-z0-9][A-Za-z0-9_.-]*$')


class PromoteError(HisControlError):
    """The promotion is refused; the message (one line) says why."""


@dataclass
class ConfigEdit:
    """One parameter file: its new text, the backup it gets first, the line changed."""

    path: Path
    backup: Path
    old_text: str
    new_text: str
    old_value: str
    line_number: int


@dataclass
class Plan:
    """Everything the promotion writes, checked, nothing written yet."""

    source: Path
    sha256: str
    model: PlantModel
    config_dir: Path
    target: Path
    relative: str
    text: str
    edits: list[ConfigEdit]
    notes: list[str]


# --- the source ------------------------------------------------------------------------------

def _same_tf(a: TransferFunction, b: TransferFunction, rel: float = 1e-9) -> bool:
    def close(x: Sequence[float], y: Sequence[float]) -> bool:
        return len(x) == len(y) and all(
            math.isclose(p, q, rel_tol=rel, abs_tol=1e-300) for p, q in zip(x, y))
    return close(a.num, b.num) and close(a.den, b.den)


def find_model(source: Path) -> Path:
    """The model file ``source`` names: the file itself, a folder's ``model.yaml``, or the
    open-loop model of a his_experiment run folder (the ``fvi/*/model.yaml`` its
    ``results.json`` gives as identified); PromoteError when there is none or no way to
    tell which."""
    if source.is_file():
        return source
    if not source.is_dir():
        raise PromoteError(f'{source}: no such file or folder')
    if (source / 'model.yaml').is_file():
        return source / 'model.yaml'
    if (source / MANIFEST).is_file():
        return _run_model(source)
    candidates = sorted((source / 'fvi').glob('*/model.yaml'))
    if not candidates:
        raise PromoteError(f'{source}: no model.yaml in it, nor in fvi/*/ (a his_experiment '
                           'run folder without identification?)')
    if len(candidates) == 1:
        return candidates[0]
    names = ', '.join(str(c.relative_to(source).parent) for c in candidates)
    identified = None
    try:
        identified = json.loads((source / 'results.json').read_text()).get('identified')
    except (OSError, ValueError, AttributeError):
        pass
    if isinstance(identified, Mapping):
        try:
            ident = TransferFunction.from_coefficients(identified['num'], identified['den'])
        except (KeyError, TypeError, ValueError, HisControlError):
            ident = None
        if ident is not None:
            matches = []
            for c in candidates:
                try:
                    if _same_tf(load_model(c).si().scaled(TO_PAPER), ident):
                        matches.append(c)
                except HisControlError:
                    continue
            if len(matches) == 1:
                return matches[0]
    raise PromoteError(f'{source}: {len(candidates)} models ({names}) and no results.json '
                       'naming the open loop\'s: give its model.yaml')


def _run_model(source: Path) -> Path:
    """The open-loop model of a run folder with a manifest: the newest finished open-loop
    stage's model as the report has it (fitted again from the stage's bag), else the one the
    sweep node wrote."""
    try:
        stages = [s for s in load_manifest(source).latest()
                  if s.kind == 'fvi' and s.label == 'open-loop']
    except RunFolderError as exc:
        raise PromoteError(str(exc)) from None
    if not stages:
        raise PromoteError(f'{source}: its run.yaml has no finished open-loop sweep')
    stage = stages[-1]
    for path in (source / FVI_FROM_BAGS / stage.name / 'model.yaml', source / stage.model):
        if stage.model and path.is_file():
            return path
    raise PromoteError(f'{source}: the open-loop stage {stage.name} left no model.yaml')


def check_model(path: Path) -> tuple[bytes, PlantModel, dict[str, Any]]:
    """The source's bytes, the model and its parsed mapping; PromoteError if it does not
    load or is unstable."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise PromoteError(f'cannot read {path}: {exc.strerror or type(exc).__name__}') \
            from None
    try:
        model = model_from_text(data, str(path))
        doc = load_yaml_text(data)
    except (HisControlError, YamlError) as exc:
        raise PromoteError(f'model refused: {exc}') from None
    poles = model.tf.poles()
    unstable = [p for p in poles if p.real >= 0.0]
    if unstable:
        shown = ', '.join(f'{p.real:.4g}{p.imag:+.4g}j' for p in unstable[:4])
        raise PromoteError(f'{path}: unstable model ({len(unstable)} pole(s) with Re >= 0: '
                           f'{shown}): not promoted')
    return data, model, dict(doc)


# --- the config folder -----------------------------------------------------------------------

def default_config_dir() -> Path:
    """The source tree's ``config/`` (an editable install or a checkout), else the first share
    folder's (:func:`his_control.resources.share_dirs`); PromoteError if there is none."""
    source = Path(__file__).resolve().parents[2] / 'config'
    if source.is_dir():
        return source
    dirs = share_dirs()
    if dirs:
        return dirs[0] / 'config'
    raise PromoteError('no config folder found: name one with --config DIR')


def _writable(path: Path) -> bool:
    return os.access(path, os.W_OK)


def node_values(config_dir: Path, node: str) -> dict[str, Any]:
    """What ``node`` runs with from its file in ``config_dir``: the file's parameters over the
    rig file's constants (the rig file it names, looked up in ``config_dir`` first)."""
    path = config_dir / NODE_FILES[node]
    params = load_node_yaml(path, node, warn=lambda line: None)
    rig_file = params.get('rig_file', RIG_FILE)
    if not isinstance(rig_file, str):
        raise ConfigError(f'parameter file {path}: rig_file must be a file name')
    rig = config_dir / rig_file
    if not rig.is_file():
        rig = config_path(rig_file)
    return {**rig_defaults(node, load_rig(rig)), **params}


def check_nodes(config_dir: Path, model: PlantModel) -> None:
    """The estimator's filter and the controller's LQR built on ``model`` with the folder's
    parameters, as the nodes would at start; PromoteError with the reason if not."""
    plant = model.si()
    try:
        est = node_values(config_dir, 'roll_estimator')
        ctrl = node_values(config_dir, 'lqr_controller')
        est_p = from_flat(RollEstimatorParams,
                          {k: v for k, v in est.items() if k in flat_fields(RollEstimatorParams)})
        ctrl_p = from_flat(LqrControllerParams, {
            k: v for k, v in ctrl.items() if k in flat_fields(LqrControllerParams)})
    except HisControlError as exc:
        raise PromoteError(f'config folder {config_dir}: {exc}') from None
    try:
        RollEstimator(est_p, plant)
    except (HisControlError, ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        raise PromoteError(f'the roll estimator cannot run on the model: {exc}') from None
    try:
        design_lqr(plant, ctrl_p.design)
    except (HisControlError, ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        raise PromoteError(f'the controller cannot design on the model ({ctrl_p.design.preset}'
                           f'): {exc}') from None


def edit_model_line(text: str, value: str, where: str) -> tuple[str, str, int]:
    """``text`` with its one ``model_file:`` line set to ``value`` (its comment kept, at its
    column when there is room); the old value and the line number. PromoteError when the
    line is not there exactly once."""
    lines = text.splitlines(keepends=True)
    found = [(i, m) for i, line in enumerate(lines)
             if (m := _LINE.match(line.rstrip('\r\n'))) is not None]
    mentions = sum(1 for line in lines if re.match(r'^[ \t]*model_file[ \t]*:', line))
    if len(found) != 1 or mentions != 1:
        n = max(len(found), mentions)
        if n == 0:
            raise PromoteError(f'{where}: no "{KEY}: <path>" line to edit')
        raise PromoteError(f'{where}: {n} "{KEY}:" lines where exactly one is edited: set it '
                           'by hand')
    i, m = found[0]
    old = m.group('value')
    pad = m.group('pad')
    if m.group('rest') is not None:
        pad = ' ' * max(1, len(pad) + len(old) - len(value))
        tail = pad + m.group('rest')
    else:
        tail = ''
    ending = lines[i][len(lines[i].rstrip('\r\n')):]
    lines[i] = f'{m.group("lead")}{m.group("gap")}{value}{tail}{ending}'
    return ''.join(lines), old.strip('"\''), i + 1


def _free(path_of: Callable[[int], Path], start: int = 1) -> Path:
    """``path_of(n)`` for the first n from ``start`` that names nothing yet."""
    n = start
    while True:
        path = path_of(n)
        if not os.path.lexists(path):
            return Path(path)
        n += 1


def _backup_names(path: Path) -> Callable[[int], Path]:
    """n -> ``<path>.bak_<n>``."""
    return lambda n: path.with_name(f'{path.name}.bak_{n}')


def next_version(models: Path, name: str) -> Path:
    """``models/<name>_v<N>.yaml``, N one more than the highest there (1 for the first)."""
    pattern = re.compile(rf'^{re.escape(name)}_v(\d+)\.yaml$')
    taken = [int(m.group(1)) for p in (models.iterdir() if models.is_dir() else [])
             if (m := pattern.match(p.name))]
    return _free(lambda n: models / f'{name}_v{n}.yaml', max(taken, default=0) + 1)


# --- the promoted file -----------------------------------------------------------------------

def provenance(source: Path, sha256: str, doc: Mapping[str, Any], when: str) -> dict[str, Any]:
    """The ``provenance:`` mapping of a promoted model."""
    out: dict[str, Any] = {'source': str(source), 'sha256': sha256, 'promoted_utc': when,
                           'his_control_version': __version__}
    fit = {k[4:] if k.startswith('fit_') else k: doc[k] for k in FIT_KEYS if k in doc}
    if fit:
        out['fit'] = fit
    if isinstance(doc.get('provenance'), Mapping):
        out['previous'] = dict(doc['provenance'])
    return out


def promoted_text(doc: Mapping[str, Any], prov: Mapping[str, Any], relative: str) -> str:
    """The promoted file: a comment header, then the source's keys with ``provenance``."""
    body = {k: v for k, v in doc.items() if k != 'provenance'}
    body['provenance'] = dict(prov)
    header = [f'# Promoted by his_model_promote (his_control {prov["his_control_version"]}) '
              f'on {prov["promoted_utc"]}',
              f'# from {prov["source"]}',
              f'# (sha256 {prov["sha256"]}).',
              f'# roll_estimator.yaml and lqr_controller.yaml name it as {KEY}: {relative}']
    return '\n'.join(header) + '\n' + yaml.dump(body, Dumper=_PlainDumper, sort_keys=False)


class _PlainDumper(yaml.SafeDumper):
    """safe_dump without anchors and aliases (a value shared by two keys written twice)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def plan(source_arg: Path, config_dir: Path, name: str = 'identified',
         now: datetime.datetime | None = None) -> Plan:
    """Check everything and prepare every text; PromoteError (one line) on any refusal."""
    if not _NAME.match(name):
        raise PromoteError(f'--name {name!r}: letters, digits, "_", "-", "." only')
    source = find_model(source_arg).resolve()
    data, model, doc = check_model(source)
    sha = hashlib.sha256(data).hexdigest()
    config_dir = config_dir.resolve()
    if not config_dir.is_dir():
        raise PromoteError(f'config folder {config_dir}: no such folder')
    missing = [f for f in NODE_FILES.values() if not (config_dir / f).is_file()]
    if missing:
        raise PromoteError(f'config folder {config_dir} has no {" or ".join(missing)}')
    check_nodes(config_dir, model)
    models = config_dir / 'models'
    if models.exists() and not models.is_dir():
        raise PromoteError(f'{models} is a file, not a folder')
    for path in [config_dir, *([models] if models.is_dir() else []),
                 *(config_dir / f for f in NODE_FILES.values())]:
        if not _writable(path):
            raise PromoteError(f'{path} is read-only: nothing promoted')
    target = next_version(models, name)
    relative = target.relative_to(config_dir).as_posix()
    when = (now or datetime.datetime.now(datetime.timezone.utc)).strftime('%Y-%m-%dT%H:%M:%SZ')
    text = promoted_text(doc, provenance(source, sha, doc, when), relative)
    check = model_from_text(text, str(target))
    if not (check.tf == model.tf and check.input_unit == model.input_unit
            and check.output_unit == model.output_unit):
        raise PromoteError(f'{target}: the copy would not read back as the source model')
    edits = []
    for node, filename in NODE_FILES.items():
        path = config_dir / filename
        try:
            old_text = path.read_bytes().decode()      # as it is: line endings kept
        except (OSError, UnicodeDecodeError) as exc:
            raise PromoteError(f'cannot read {path}: {exc}') from None
        new_text, old_value, line = edit_model_line(old_text, relative, str(path))
        _check_edit(path, node, old_text, new_text, relative)
        backup = _free(_backup_names(path))
        edits.append(ConfigEdit(path, backup, old_text, new_text, old_value, line))
    notes = _notes(models, target, relative, sha, model, edits, config_dir)
    return Plan(source, sha, model, config_dir, target, relative, text, edits, notes)


def _check_edit(path: Path, node: str, old_text: str, new_text: str, relative: str) -> None:
    """The edited file reads as the old one with only ``model_file`` changed."""
    def params(text: str) -> dict[str, Any]:
        doc = load_yaml_text(text)
        section = doc.get(node) or doc.get('/' + node) if isinstance(doc, Mapping) else None
        values = section.get('ros__parameters') if isinstance(section, Mapping) else None
        if not isinstance(values, Mapping):
            raise PromoteError(f'{path}: no {node}.ros__parameters section holds the '
                               f'{KEY}: line')
        return dict(values)
    try:
        before, after = params(old_text), params(new_text)
    except YamlError as exc:
        raise PromoteError(f'{path}: {exc}') from None
    if after.get(KEY) != relative or {k: v for k, v in after.items() if k != KEY} != {
            k: v for k, v in before.items() if k != KEY}:
        raise PromoteError(f'{path}: the {KEY}: line is not {node}\'s own parameter: set it '
                           'by hand')


def _notes(models: Path, target: Path, relative: str, sha: str, model: PlantModel,
           edits: list[ConfigEdit], config_dir: Path) -> list[str]:
    notes = []
    for p in sorted(models.glob('*.yaml')) if models.is_dir() else []:
        try:
            doc = load_yaml_text(p.read_bytes())
        except (OSError, YamlError):
            continue
        prov = doc.get('provenance') if isinstance(doc, Mapping) else None
        if isinstance(prov, Mapping) and prov.get('sha256') == sha:
            notes.append(f'{p.name} holds the same source (sha256 {sha[:12]}...)')
    n = len(model.tf.den) - 1
    changed = {}
    for e in edits:
        old = _old_model(e.old_value, config_dir)
        if old is not None and len(old.tf.den) - 1 != n:
            changed[e.path.name] = len(old.tf.den) - 1
    if changed:
        was = ', '.join(f'{k} {v}' for k, v in changed.items())
        notes.append(f'the model has {n} pole(s), the one it replaces had another number '
                     f'({was}): restart the nodes (a running lqr_controller refuses a model '
                     'of another order)')
    found = node_lookup(relative, target)
    if found != target:
        how = f'HIS_CONTROL_SHARE={config_dir.parent} or ' if config_dir.name == 'config' \
            else ''
        notes.append(f'the nodes look {relative} up in the working folder, then in the share '
                     f'folders\' config/ (from here: {found or "not found"}): run them with '
                     f'{how}the working folder {config_dir}')
    return notes


def _old_model(value: str, config_dir: Path) -> PlantModel | None:
    """The model a parameter file named before (looked up beside it first), if it loads."""
    candidates = [Path(value)] if os.path.isabs(value) else [config_dir / value]
    if not os.path.isabs(value):
        try:
            candidates.append(config_path(value))
        except ConfigError:
            pass
    for c in candidates:
        try:
            return load_model(c)
        except HisControlError:
            continue
    return None


def node_lookup(relative: str, target: Path) -> Path | None:
    """Where a node started here would find ``model_file: relative`` once ``target`` is
    written: :func:`his_control.resources.config_path`'s order (the working folder, then each
    share folder's config/), the first that exists or is ``target``; None if none."""
    for candidate in [Path(relative), *(d / 'config' / relative for d in share_dirs())]:
        if candidate.resolve() == target:
            return target
        if candidate.exists():
            return candidate.resolve()
    return None


# --- doing it --------------------------------------------------------------------------------

def execute(p: Plan) -> None:
    """Write the model (never over a file), the backups (never over a file), the edits."""
    p.target.parent.mkdir(exist_ok=True)
    with open(p.target, 'x', newline='') as f:
        f.write(p.text)
    for e in p.edits:
        with open(e.backup, 'x', newline='') as f:
            f.write(e.old_text)
        tmp = e.path.with_name(f'.{e.path.name}.his_model_promote.tmp')
        with open(tmp, 'w', newline='') as f:
            f.write(e.new_text)
        try:
            os.chmod(tmp, e.path.stat().st_mode & 0o7777)
            os.replace(tmp, e.path)
        finally:
            if tmp.exists():
                tmp.unlink()


def describe(p: Plan, dry_run: bool) -> list[str]:
    """What the promotion does (or would do), one line each."""
    would = 'would ' if dry_run else ''
    tf = p.model.tf
    lines = [f'{p.source}: num {[float(f"{c:.6g}") for c in tf.num]} den '
             f'{[float(f"{c:.6g}") for c in tf.den]} ({p.model.output_unit} per '
             f'{p.model.input_unit}), stable, sha256 {p.sha256}',
             f'{would}write {p.target}']
    for e in p.edits:
        lines.append(f'{would}back up {e.path.name} as {e.backup.name} and set line '
                     f'{e.line_number} {KEY}: {e.old_value} -> {p.relative}')
    return lines + [f'note: {n}' for n in p.notes]


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit code (2: refused)."""
    parser = argparse.ArgumentParser(prog='his_model_promote',
                                     description=__doc__.split('\n')[0])
    parser.add_argument('source', type=Path, help='a model.yaml, an FVI result folder or a '
                        'his_experiment run folder')
    parser.add_argument('--config', type=Path, default=None,
                        help='the config folder (default: the package\'s source config/)')
    parser.add_argument('--name', default='identified',
                        help='the promoted file\'s name before _v<N>.yaml (default identified)')
    parser.add_argument('--dry-run', action='store_true', help='print what would be done, '
                        'write nothing')
    args = parser.parse_args(argv)
    try:
        config_dir = args.config if args.config is not None else default_config_dir()
        p = plan(args.source, config_dir, args.name)
    except PromoteError as exc:
        print(f'his_model_promote: {exc}', file=sys.stderr)
        return 2
    if not args.dry_run:
        try:
            execute(p)
        except OSError as exc:
            print(f'his_model_promote: {exc.filename or ""}: '
                  f'{exc.strerror or type(exc).__name__}: stopped (see the files above)',
                  file=sys.stderr)
            return 2
    for line in describe(p, args.dry_run):
        print(f'his_model_promote: {line}')
    return 0
