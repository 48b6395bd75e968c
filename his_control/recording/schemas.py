"""Full ``ros2msg`` schemas of message types, built from the ``.msg`` files in share folders.

An MCAP file of the ``ros2`` profile carries, for each message type, its definition followed by
the definitions of every type it uses, each after a separator line and a ``MSG:`` line::

    std_msgs/Header header
    float64[] position
    ================================================================================
    MSG: std_msgs/Header
    builtin_interfaces/Time stamp
    string frame_id
    ================================================================================
    MSG: builtin_interfaces/Time
    int32 sec
    uint32 nanosec

The order is rosbag2's (``rosbag2_cpp`` LocalMessageDefinitionSource): depth first, the
dependencies of each type sorted by name, each type once. Pure file parsing: the ``.msg`` files
are looked up in ``<prefix>/share/<pkg>/msg/`` for each prefix of ``AMENT_PREFIX_PATH``, then in
``sys.prefix/share`` (the PyPI wheels install them there). The type hash (``RIHS01_...``) is read
from the ``.json`` type description that Jazzy installs beside each ``.msg``.
"""
from __future__ import annotations

import functools
import json
import os
import re
import sys
from pathlib import Path
from typing import Sequence

from his_control.core.errors import SchemaError

SEPARATOR = '=' * 80
PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                        'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})
_NAME = r'[A-Za-z][A-Za-z0-9_]*'
_TYPE_RE = re.compile(rf'^({_NAME})/(?:({_NAME})/)?({_NAME})$')
_MAX_DEPTH = 50


def share_dirs(extra: Sequence[str | os.PathLike[str]] = ()) -> list[Path]:
    """Share folders searched for ``<pkg>/msg/<Type>.msg``, in order, existing ones only."""
    candidates = [Path(p) for p in extra]
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / 'share')
    candidates.append(Path(sys.prefix) / 'share')
    seen: list[Path] = []
    for c in candidates:
        if c.is_dir() and c not in seen:
            seen.append(c)
    return seen


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (pkg, 'msg', Type); SchemaError if malformed."""
    m = _TYPE_RE.match(type_name.strip())
    if not m:
        raise SchemaError(f'message type {type_name!r} is not of the form pkg/msg/Type')
    return m.group(1), m.group(2) or 'msg', m.group(3)


def canonical_type_name(type_name: str) -> str:
    """The ``pkg/msg/Type`` spelling of a type name."""
    pkg, ns, name = split_type_name(type_name)
    return f'{pkg}/{ns}/{name}'


@functools.lru_cache(maxsize=512)
def _find(pkg: str, ns: str, name: str, ext: str, dirs: tuple[Path, ...]) -> Path | None:
    for d in dirs:
        path = d / pkg / ns / f'{name}{ext}'
        if path.is_file():
            return path
    return None


def definition_path(type_name: str, dirs: Sequence[Path] | None = None) -> Path:
    """Path of the ``.msg`` file of ``type_name``; SchemaError naming the folders searched."""
    pkg, ns, name = split_type_name(type_name)
    search = tuple(dirs if dirs is not None else share_dirs())
    path = _find(pkg, ns, name, '.msg', search)
    if path is None:
        raise SchemaError(f'no definition of {pkg}/{ns}/{name}: {pkg}/{ns}/{name}.msg is in none '
                          f'of {", ".join(str(d) for d in search) or "(no share folders)"}')
    return path


def dependencies(text: str, package: str) -> list[str]:
    """The non-primitive field types a ``.msg`` text uses, as written (``pkg/Type``), sorted."""
    deps: set[str] = set()
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith('#'):
            continue
        token = line.split()[0]
        base = re.sub(r'\[[^\]]*\]$', '', token).split('<=')[0]
        if base in PRIMITIVES:
            continue
        deps.add(base if '/' in base else f'{package}/{base}')
    return sorted(deps)


def full_schema(type_name: str, dirs: Sequence[Path] | None = None) -> str:
    """The concatenated ``ros2msg`` definition of ``type_name`` with all nested types."""
    search = tuple(dirs if dirs is not None else share_dirs())
    return _full_schema(canonical_type_name(type_name), search)


@functools.lru_cache(maxsize=256)
def _full_schema(type_name: str, dirs: tuple[Path, ...]) -> str:
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise SchemaError(f'definition of {type_name} nests deeper than {_MAX_DEPTH} levels')
        pkg, _, _ = split_type_name(name)
        try:
            text = definition_path(name, dirs).read_text()
        except OSError as exc:
            raise SchemaError(f'cannot read the definition of {name}: {exc}') from None
        out = text
        for dep in dependencies(text, pkg):
            key = canonical_type_name(dep)
            if key in seen:
                continue
            seen.add(key)
            out += f'\n{SEPARATOR}\nMSG: {dep}\n' + append(dep, depth - 1)
        return out

    return append(type_name, _MAX_DEPTH)


def type_hash(type_name: str, dirs: Sequence[Path] | None = None) -> str:
    """The ``RIHS01_...`` hash of ``type_name`` from its installed type description, or ''."""
    pkg, ns, name = split_type_name(type_name)
    path = _find(pkg, ns, name, '.json', tuple(dirs if dirs is not None else share_dirs()))
    if path is None:
        return ''
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return ''
    wanted = f'{pkg}/{ns}/{name}'
    for entry in doc.get('type_hashes', []):
        if isinstance(entry, dict) and entry.get('type_name') == wanted:
            return str(entry.get('hash_string', ''))
    return ''
