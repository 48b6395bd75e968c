"""Write a fitted LVDT calibration into a copy of the driver's parameter file.

:func:`write_calibration_config` reads a node-keyed ROS 2 parameter file (as
``config/lvdt_driver.yaml``) with the bounded loader, replaces the ``calibration`` section of
one node's ``ros__parameters`` and writes the result to a new file: every other line (other
nodes, other parameters, their comments) is kept as it was, the new section carries a
provenance comment (tool, date, points, residuals). The text is edited in place only when
the edit parses back to exactly the intended document; otherwise (flow style, anchors, an
unusual layout) the whole document is dumped again and its comments are lost (said in the
result and in the file's first line).

Nothing is overwritten: an existing output is refused unless ``force``, and even then the
old file is first copied to ``<name>.<UTC time>.bak``. The written file is checked with the
driver's own loading (:func:`~his_control.core.params.load_node_yaml` and
:class:`~his_control.core.lvdt.params.LvdtDriverParams`) before it takes the output's
name, so a calibration the driver would refuse is never written (SampleError).
"""
from __future__ import annotations

import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from his_control.core.errors import ConfigError, SampleError
from his_control.core.lvdt.fitting import CalibrationFit
from his_control.core.lvdt.params import LvdtDriverParams
from his_control.core.params import from_flat, load_node_yaml
from his_control.core.yaml_io import YamlError, load_yaml_file, load_yaml_text

#: First words of the provenance comment: an old one above the section is replaced.
PROVENANCE_MARK = '# calibrated by '


@dataclass(frozen=True)
class WrittenConfig:
    """Where the calibration went: the file, the backup of what it replaced (``force``),
    whether the source's comments and layout were kept."""

    path: Path
    backup: Path | None
    comments_kept: bool


def provenance_lines(fit: CalibrationFit, tool: str, when: datetime) -> list[str]:
    """The comment put above the new section: who, when, how many points, the residuals,
    and every point (volts, position, residual)."""
    lines = [f'{PROVENANCE_MARK}{tool} on {when.isoformat(timespec="seconds")}:',
             f'#   {fit.model} fit of {len(fit.volts)} points, '
             f'{min(fit.positions_m) * 1e3:.4g}..{max(fit.positions_m) * 1e3:.4g} mm; '
             f'residual max {fit.max_residual_m * 1e3:.3g} mm, rms '
             f'{fit.rms_residual_m * 1e3:.3g} mm',
             '#   points (V, mm, residual mm):']
    cells = [f'({v:.6g}, {z * 1e3:.6g}, {r * 1e3:+.3g})'
             for v, z, r in zip(fit.volts, fit.positions_m, fit.residuals_m)]
    row = '#  '
    for cell in cells:
        if len(row) + len(cell) > 88:
            lines.append(row)
            row = '#  '
        row += ' ' + cell
    lines.append(row)
    return lines


def _section(doc: Any, node: str, path: Path) -> tuple[str, Mapping[str, Any]]:
    """The key and ``ros__parameters`` of ``node`` in ``doc``; ConfigError if absent."""
    if not isinstance(doc, Mapping):
        raise ConfigError(f'parameter file {path}: expected a mapping of node names')
    for key in (node, '/' + node.lstrip('/')):
        section = doc.get(key)
        if section is None:
            continue
        params = section.get('ros__parameters') if isinstance(section, Mapping) else None
        if not isinstance(params, Mapping):
            raise ConfigError(f'parameter file {path}: {key} has no ros__parameters mapping')
        return key, params
    raise ConfigError(f'parameter file {path}: no section for node {node} (sections: '
                      f'{", ".join(str(k)[:40] for k in list(doc)[:10]) or "none"})')


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip(' '))


def _is_code(line: str) -> bool:
    stripped = line.strip()
    return bool(stripped) and not stripped.startswith('#')


def _block_end(lines: list[str], start: int, indent: int) -> int:
    """Index after the block of the key on ``lines[start]`` (deeper lines, blanks and
    comments inside it); trailing blanks and comments stay outside."""
    end = start + 1
    last = start
    while end < len(lines):
        if _is_code(lines[end]):
            if _indent(lines[end]) <= indent:
                break
            last = end
        end += 1
    return last + 1


def _find_key(lines: list[str], lo: int, hi: int, key: str, indent: int | None) -> int | None:
    pattern = re.compile(r"^( *)(['\"]?)" + re.escape(key) + r"\2\s*:(\s|$)")
    for i in range(lo, hi):
        m = pattern.match(lines[i])
        if m and (indent is None or len(m.group(1)) == indent):
            return i
    return None


def _render(calibration: Mapping[str, Any], indent: str, comments: Mapping[str, str],
            provenance: Sequence[str]) -> list[str]:
    """The section's lines; ``comments``: the old end-of-line comments of the fields whose
    value is unchanged (one on a changed value may describe the old one)."""
    text = yaml.safe_dump({'calibration': dict(calibration)}, default_flow_style=None,
                          sort_keys=False, width=1000)
    out = [indent + line for line in provenance]
    for line in text.splitlines():
        key = line.strip().split(':', 1)[0]
        comment = comments.get(key, '') if line.startswith('  ') else ''
        out.append(indent + line + comment)
    return out


def _same(text: str, old: Any, new: Any) -> bool:
    """Whether a field's value is unchanged (and ``text`` is what it was written as)."""
    try:
        return bool(load_yaml_text(text.strip() or 'null') == old == new)
    except YamlError:
        return False


def _edited_text(text: str, node_key: str, calibration: Mapping[str, Any],
                 old: Mapping[str, Any], provenance: Sequence[str]) -> str | None:
    """``text`` with the node's calibration section replaced, or None when its layout is not
    the plain block style this edit understands."""
    lines = text.splitlines()
    top = _find_key(lines, 0, len(lines), node_key.lstrip('/'), 0)
    if top is None:
        top = _find_key(lines, 0, len(lines), node_key, 0)
    if top is None:
        return None
    top_end = _block_end(lines, top, 0)
    rp = _find_key(lines, top + 1, top_end, 'ros__parameters', None)
    if rp is None:
        return None
    rp_indent = _indent(lines[rp])
    rp_end = _block_end(lines, rp, rp_indent)
    child = next((_indent(line) for line in lines[rp + 1:rp_end] if _is_code(line)), None)
    if child is None or child <= rp_indent:
        return None
    cal = _find_key(lines, rp + 1, rp_end, 'calibration', child)
    if cal is None:
        start = end = rp_end
        comments: dict[str, str] = {}
    else:
        end = _block_end(lines, cal, child)
        start = cal
        # An earlier run's provenance comment right above the section goes with it.
        k = cal
        while k > rp + 1 and lines[k - 1].strip().startswith('#'):
            k -= 1
            if lines[k].strip().startswith(PROVENANCE_MARK.strip()):
                start = k
                break
        comments = {}
        for line in lines[cal + 1:end]:
            m = re.match(r'^\s*([A-Za-z_][\w]*)\s*:([^#]*?)(\s+#.*)$', line)
            if m and m.group(1) in old and _same(m.group(2), old[m.group(1)],
                                                 calibration.get(m.group(1))):
                comments[m.group(1)] = m.group(3)
    new = lines[:start] + _render(calibration, ' ' * child, comments, provenance) + \
        lines[end:]
    return '\n'.join(new) + '\n'


def _replaced(doc: Mapping[str, Any], node_key: str,
              calibration: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(doc)
    section = dict(out[node_key])
    params = dict(section['ros__parameters'])
    params['calibration'] = dict(calibration)
    section['ros__parameters'] = params
    out[node_key] = section
    return out


def _backup_path(path: Path, when: datetime) -> Path:
    stamp = when.astimezone(timezone.utc).strftime('%Y%m%dT%H%M%SZ')
    candidate = path.with_name(f'{path.name}.{stamp}.bak')
    n = 2
    while candidate.exists():
        candidate = path.with_name(f'{path.name}.{stamp}_{n}.bak')
        n += 1
    return candidate


def calibrated_text(config: str | Path, node: str, fit: CalibrationFit,
                    provenance: Sequence[str]) -> tuple[str, bool]:
    """The new file's text and whether the source's comments were kept; ConfigError when
    the source cannot be read or has no section for ``node``."""
    config = Path(config)
    try:
        doc = load_yaml_file(config)
        text = config.read_bytes().decode('utf-8')
    except YamlError as exc:
        raise ConfigError(f'cannot read parameter file {config}: {exc}') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f'cannot read parameter file {config}: {exc}') from None
    key, params = _section(doc, node, config)
    old = params.get('calibration')
    calibration = dict(old) if isinstance(old, Mapping) else {}
    calibration.update(fit.values())
    wanted = _replaced(doc, key, calibration)
    edited = _edited_text(text, key, calibration, dict(old) if isinstance(old, Mapping) else {},
                          provenance)
    if edited is not None:
        try:
            if load_yaml_text(edited) == wanted:
                return edited, True
        except YamlError:
            pass
    head = [f'# {node}: calibration rewritten; the comments and layout of {config.name} '
            'were not kept'] + list(provenance)
    return '\n'.join(head) + '\n' + yaml.safe_dump(wanted, sort_keys=False,
                                                   default_flow_style=None), False


def write_calibration_config(config: str | Path, node: str, fit: CalibrationFit,
                             output: str | Path, *, tool: str, force: bool = False,
                             when: datetime | None = None) -> WrittenConfig:
    """Write ``config`` with ``node``'s calibration replaced by ``fit`` to ``output`` (module
    doc). ConfigError: unreadable source, no such node, an existing output without
    ``force``, an output that cannot be written. SampleError: the driver would refuse the
    result (nothing written)."""
    when = when or datetime.now(timezone.utc)
    output = Path(output)
    text, kept = calibrated_text(config, node, fit, provenance_lines(fit, tool, when))
    if output.is_dir():
        raise ConfigError(f'output {output} is a folder: name a file')
    if output.exists() and not force:
        raise ConfigError(f'output {output} exists: name a new file (or --force, which keeps '
                          'a backup of the old one)')
    folder = output.parent if str(output.parent) else Path('.')
    try:
        fd, tmp_name = tempfile.mkstemp(dir=folder, prefix=f'.{output.name}.', suffix='.tmp')
    except OSError as exc:
        raise ConfigError(f'cannot write {output}: {exc.strerror}') from None
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, 'w') as f:
            f.write(text)
        os.chmod(tmp, 0o644)
        try:
            from_flat(LvdtDriverParams, load_node_yaml(tmp, node, warn=lambda _: None))
        except ConfigError as exc:
            raise SampleError(f'the driver would refuse the calibrated {node}: '
                              f'{str(exc).replace(str(tmp), str(output))}') from None
        backup = None
        if output.exists():
            backup = _backup_path(output, when)
            shutil.copy2(output, backup)
            os.replace(tmp, output)
        else:
            try:
                os.link(tmp, output)      # fails if the name was taken meanwhile
            except FileExistsError:
                raise ConfigError(f'output {output} exists: name a new file') from None
            except OSError:               # no hard links here: an exclusive create instead
                with open(output, 'x') as f:
                    f.write(text)
        return WrittenConfig(output, backup, kept)
    except OSError as exc:
        raise ConfigError(f'cannot write {output}: {exc.strerror or exc}') from None
    finally:
        if tmp.exists():
            tmp.unlink()
