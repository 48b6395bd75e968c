"""Parameter dataclasses: defaults, units in names, bounds in metadata, validation on creation.

One frozen dataclass per component. ``param()`` declares a field with its bounds and a
description; ``Params.__post_init__`` checks every field, so an invalid object cannot exist.
The same dataclasses are turned into declared ROS parameters by ``his_control.ros.params`` and
loaded offline from the YAML files in ``config/`` by :func:`load_node_yaml`.
Nested dataclass fields give dotted parameter names (``actuator.max_speed_rad_s``).
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import warnings
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, TypeVar

from his_control.core.errors import ConfigError
from his_control.core.yaml_io import YamlError, load_yaml_file

P = TypeVar('P', bound='Params')

_SCALAR_TYPES = (bool, int, float, str)


def param(default: Any, description: str, *, lo: float | None = None,
          hi: float | None = None, lo_open: bool = False,
          choices: tuple[str, ...] | None = None, read_only: bool = False) -> Any:
    """Declare a parameter field: default, description, inclusive bounds (or choices)."""
    meta = {'description': description, 'lo': lo, 'hi': hi, 'lo_open': lo_open,
            'choices': choices, 'read_only': read_only}
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def nested(cls: type[Params], *, read_only: bool = False) -> Any:
    """Declare a field holding a nested parameter group (dotted names ``field.sub``).

    ``read_only``: every parameter of the group takes effect only at start (as
    ``param(..., read_only=True)`` on each of its fields).
    """
    return dataclasses.field(default_factory=cls,
                             metadata={'nested': cls, 'read_only': read_only})


def _nested_type(f: dataclasses.Field[Any]) -> type[Params] | None:
    return f.metadata.get('nested')


class Params:
    """Base of the parameter dataclasses: validates every field after construction."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if _nested_type(f) is not None:
                if not isinstance(value, f.metadata['nested']):
                    raise ConfigError(f'{f.name}: expected a {f.metadata["nested"].__name__}')
                continue
            object.__setattr__(self, f.name, _check_field(type(self).__name__, f, value))
        self.check()

    def check(self) -> None:
        """Cross-field checks; subclasses raise ConfigError with the reason."""


def _shown(value: Any) -> str:
    """``repr(value)`` for a refusal, cut short: a refusal never echoes a long document."""
    text = repr(value)
    if len(text) <= 80:
        return text
    size = f' of {len(value)} items' if isinstance(value, (list, tuple, dict)) else ''
    return f'{text[:60]}... ({type(value).__name__}{size})'


def _check_field(owner: str, f: dataclasses.Field[Any], value: Any) -> Any:
    meta = f.metadata
    name = f.name
    if f.default is not dataclasses.MISSING:
        default = f.default
    elif f.default_factory is not dataclasses.MISSING:
        default = f.default_factory()
    else:
        raise TypeError(f'{owner}.{name}: a Params field needs a default')
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f'{name}={_shown(value)}: expected true or false')
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f'{name}={_shown(value)}: expected a number')
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f'{name}={_shown(value)}: must be finite')
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f'{name}={_shown(value)}: expected an integer')
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f'{name}={_shown(value)}: expected a string')
        if meta.get('choices') and value not in meta['choices']:
            raise ConfigError(
                f'{name}={_shown(value)}: must be one of {", ".join(meta["choices"])}')
        return value
    elif isinstance(default, list):
        if not isinstance(value, (list, tuple)) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise ConfigError(f'{name}={_shown(value)}: expected a list of numbers')
        value = [float(v) for v in value]
        if not all(math.isfinite(v) for v in value):
            raise ConfigError(f'{name}={_shown(value)}: every element must be finite')
        return value
    lo, hi = meta.get('lo'), meta.get('hi')
    if lo is not None:
        if meta.get('lo_open') and not value > lo:
            raise ConfigError(f'{name}={_shown(value)}: must be greater than {lo} '
                              f'({meta["description"]})')
        if not meta.get('lo_open') and value < lo:
            raise ConfigError(f'{name}={_shown(value)}: must be at least {lo} '
                              f'({meta["description"]})')
    if hi is not None and value > hi:
        raise ConfigError(f'{name}={_shown(value)}: must be at most {hi} ({meta["description"]})')
    return value


def flat_fields(cls: type[Params], prefix: str = '') -> dict[str, dataclasses.Field[Any]]:
    """Map dotted parameter names to their fields, nested dataclasses included."""
    out: dict[str, dataclasses.Field[Any]] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        t = _nested_type(f)
        if t is not None:
            out.update(flat_fields(t, f'{prefix}{f.name}.'))
        else:
            out[prefix + f.name] = f
    return out


def read_only_names(cls: type[Params], prefix: str = '') -> set[str]:
    """Dotted names of the parameters that take effect only at start: fields marked
    ``read_only``, and every field of a group marked so (``nested(..., read_only=True)``)."""
    out: set[str] = set()
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        t = _nested_type(f)
        name = prefix + f.name
        if t is not None:
            out |= set(flat_fields(t, name + '.')) if f.metadata.get('read_only') else \
                read_only_names(t, name + '.')
        elif f.metadata.get('read_only'):
            out.add(name)
    return out


def to_flat(obj: Params, prefix: str = '') -> dict[str, Any]:
    """Dotted-name values of a parameter object (lists copied)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out.update(to_flat(value, f'{prefix}{f.name}.'))  # type: ignore[arg-type]
        else:
            out[prefix + f.name] = list(value) if isinstance(value, list) else value
    return out


def from_flat(cls: type[P], values: Mapping[str, Any], prefix: str = '',
              base: P | None = None) -> P:
    """Build ``cls`` from dotted names; unknown names are refused; missing keep the default.

    ``base`` gives the values for names not in ``values`` (a parameter change at run time).
    """
    known = flat_fields(cls, prefix)
    unknown = sorted(k for k in values if k.startswith(prefix) and k not in known)
    if unknown:
        shown = ', '.join(_shown(k)[1:-1] if isinstance(k, str) else _shown(k)
                          for k in unknown[:10])
        if len(unknown) > 10:
            shown += f' and {len(unknown) - 10} more'
        raise ConfigError(f'unknown parameter(s) {shown} for {cls.__name__}; '
                          f'known: {", ".join(sorted(known))}')
    return _build(cls, values, prefix, base)


def _build(cls: type[P], values: Mapping[str, Any], prefix: str, base: P | None) -> P:
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        t = _nested_type(f)
        name = prefix + f.name
        if t is not None:
            sub_base = getattr(base, f.name) if base is not None else None
            kwargs[f.name] = _build(t, values, name + '.', sub_base)
        elif name in values:
            kwargs[f.name] = values[name]
        elif base is not None:
            kwargs[f.name] = getattr(base, f.name)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f'{prefix}{exc}') from None
    except TypeError as exc:
        raise ConfigError(f'{prefix}{cls.__name__}: {exc}') from None


def _flatten(mapping: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        if isinstance(value, Mapping):
            out.update(_flatten(value, f'{prefix}{key}.'))
        else:
            out[prefix + str(key)] = value
    return out


#: The package's node names: a parameter file may hold sections for several of them
#: (``lvdt_driver.yaml``: ``lvdt_left``, ``lvdt_right``), so none is taken for a typo.
PACKAGE_NODES = ('sim_rig', 'lvdt_driver', 'lvdt_left', 'lvdt_right', 'roll_estimator',
                 'lqr_controller', 'fvi_sweep', 'mcap_recorder', 'bag_player', 'control_loop',
                 'motor_drive', 'roll_actuator', 'pressure_sensors')


class ParamFileWarning(UserWarning):
    """A parameter file holds a section that looks meant for this node but is not read."""


def misspelled_sections(keys: Iterable[Any], node_name: str,
                        matched: Iterable[str] = ()) -> list[str]:
    """One line per section key of a parameter file that looks like a misspelling of
    ``node_name`` (``sim_rigg`` for ``sim_rig``): rclpy and the offline loader skip it
    silently, so every parameter under it is lost.

    ``node_name`` may be fully qualified (``/ns/sim_rig``); ``matched``: keys that were read
    for the node. A key that is another node of the package, or not close to the node's
    name (difflib ratio below 0.8), is left alone.
    """
    bare = node_name.rstrip('/').rsplit('/', 1)[-1]
    names = {node_name, '/' + node_name.lstrip('/'), bare, '/' + bare, '/**'}
    skip = set(matched) | names | set(PACKAGE_NODES) | {'/' + n for n in PACKAGE_NODES}
    out = []
    for key in keys:
        if not isinstance(key, str) or key in skip:
            continue
        last = key.rstrip('/').rsplit('/', 1)[-1]
        if last == bare or last in PACKAGE_NODES:
            continue    # a section for a node of that name in another namespace
        if difflib.SequenceMatcher(None, last, bare).ratio() >= 0.8:
            shown = key if len(key) <= 60 else key[:57] + '...'
            out.append(f'section {shown!r} is not read for node {node_name!r} (did you mean '
                       f'{bare!r}?): its parameters are ignored')
    return out


def load_node_yaml(path: str | Path, node_name: str,
                   warn: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Read the ``ros__parameters`` of ``node_name`` from a ROS 2 parameter file, flattened.

    Accepts the node name with or without a leading slash, the ``/**`` wildcard and
    ``/**/<node>`` (the node in any namespace, as rcl matches it). A file
    that cannot be read, is not YAML, is not a mapping of node names, or has no section for
    ``node_name`` raises ConfigError (one line: the file and the reason). What the file says
    only: :func:`his_control.core.rig_description.load_node_config` adds the rig file's
    constants (what the node runs with). A section whose key
    looks like a misspelling of ``node_name`` (:func:`misspelled_sections`) is reported, one
    line each, to ``warn`` (default: ``warnings.warn`` with :class:`ParamFileWarning`).
    """
    path = Path(path)
    try:
        doc = load_yaml_file(path)
    except YamlError as exc:
        raise ConfigError(f'cannot read parameter file {path}: {exc}') from None
    if not isinstance(doc, Mapping):
        raise ConfigError(f'parameter file {path}: expected a mapping of node names, got '
                          f'{type(doc).__name__}')
    params: dict[str, Any] = {}
    found = False
    for key in ('/**', '/**/' + node_name.lstrip('/'), node_name, '/' + node_name.lstrip('/')):
        section = doc.get(key)
        if section is None:
            continue
        found = True
        if not isinstance(section, Mapping) or not isinstance(
                section.get('ros__parameters'), Mapping):
            raise ConfigError(f'parameter file {path}: {key} has no ros__parameters mapping')
        params.update(_flatten(section['ros__parameters']))
    typos = misspelled_sections(doc, node_name)
    if not found:
        keys = [str(k)[:60] for k in list(doc)[:10]]
        sections = ', '.join(keys) + (f' and {len(doc) - 10} more' if len(doc) > 10 else '')
        hint = f'; {typos[0]}' if typos else ''
        raise ConfigError(f'parameter file {path}: no section for node {node_name} '
                          f'(sections: {sections or "none"}){hint}')
    for line in typos:
        if warn is not None:
            warn(f'parameter file {path}: {line}')
        else:
            warnings.warn(f'parameter file {path}: {line}', ParamFileWarning, stacklevel=2)
    return params
