"""Declare a parameter dataclass as ROS parameters (descriptors, ranges) and keep it current.

:class:`ParamBinding` declares every field of a :class:`his_control.core.params.Params`
subclass on a node, builds the object from the values the node was started with (YAML, launch
overrides), and revalidates every change at run time: an invalid change is refused with the
reason (``ros2 param set`` prints it) and nothing changes. A name given to the node at start
that it does not declare (a typo in the parameter file) is refused too: rclpy would ignore it.
"""
from __future__ import annotations

import dataclasses
import difflib
import sys
from typing import Any, Callable, Generic, TypeVar

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from his_control.core.errors import ConfigError, HisControlError
from his_control.core.params import misspelled_sections
from his_control.core.yaml_io import YamlError, load_yaml_file
from his_control.core.params import Params, flat_fields, from_flat, to_flat

P = TypeVar('P', bound=Params)

_BIG = sys.float_info.max

#: Parameters a node gets after its binding (the runner's ``executor``) or from rclpy itself
#: on demand (``qos_overrides.<topic>...``): never refused as unknown.
LATE_PARAMETERS = ('executor',)
_LATE_PREFIXES = ('qos_overrides.',)


def unknown_overrides(node: Node) -> list[str]:
    """Names given to ``node`` (``--params-file``, ``-p``, ``parameter_overrides``) that it
    has not declared, sorted; rclpy itself ignores them silently."""
    overrides = getattr(node, '_parameter_overrides', {}) or {}
    return sorted(name for name in overrides
                  if not node.has_parameter(name) and name not in LATE_PARAMETERS
                  and not name.startswith(_LATE_PREFIXES))


def check_overrides(node: Node) -> None:
    """ConfigError (one line) naming every parameter given to ``node`` it does not have."""
    unknown = unknown_overrides(node)
    if not unknown:
        return
    declared = list(node._parameters)  # noqa: SLF001 (rclpy has no public list of names)
    hints = []
    for name in unknown:
        close = difflib.get_close_matches(name, declared, n=1)
        hints.append(f'{name} (did you mean {close[0]}?)' if close else name)
    raise ConfigError(f'unknown parameter(s) {", ".join(hints)} for node '
                      f'{node.get_fully_qualified_name()}: not declared by it (a typo, or a '
                      'section of the parameter file meant for another node?)')


def params_files(argv: list[str]) -> list[str]:
    """The ``--params-file`` paths of the ``--ros-args`` parts of ``argv``."""
    out: list[str] = []
    ros = False
    for i, arg in enumerate(argv):
        if arg == '--ros-args':
            ros = True
        elif arg == '--':
            ros = False
        elif ros and arg == '--params-file' and i + 1 < len(argv):
            out.append(argv[i + 1])
    return out


def warn_misspelled_sections(node: Node, argv: list[str] | None = None) -> list[str]:
    """Warn (one line each) about sections of the node's ``--params-file`` files whose key
    looks like a misspelling of the node's name (``sim_rigg:``): rclpy skips them silently.

    Reads the files given on the command line (``argv``, default ``sys.argv``) with the
    bounded loader; an unreadable file is rclpy's to refuse. Returns the lines warned.
    """
    lines: list[str] = []
    for path in params_files(sys.argv if argv is None else argv):
        try:
            doc = load_yaml_file(path)
        except YamlError:
            continue
        if isinstance(doc, dict):
            lines += [f'parameter file {path}: {line}' for line in misspelled_sections(
                doc, node.get_fully_qualified_name())]
    for line in lines:
        node.get_logger().warning(line)
    return lines


def _descriptor(name: str, f: dataclasses.Field[Any], value: Any,
                read_only: bool) -> ParameterDescriptor:
    meta = f.metadata
    desc = ParameterDescriptor(name=name, description=meta.get('description', ''),
                               read_only=read_only or bool(meta.get('read_only')))
    if isinstance(value, bool):
        desc.type = ParameterType.PARAMETER_BOOL
    elif isinstance(value, float):
        desc.type = ParameterType.PARAMETER_DOUBLE
        lo, hi = meta.get('lo'), meta.get('hi')
        if lo is not None or hi is not None:
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(lo) if lo is not None else -_BIG,
                to_value=float(hi) if hi is not None else _BIG, step=0.0)]
    elif isinstance(value, int):
        desc.type = ParameterType.PARAMETER_INTEGER
        lo, hi = meta.get('lo'), meta.get('hi')
        if lo is not None and hi is not None:
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
    elif isinstance(value, str):
        desc.type = ParameterType.PARAMETER_STRING
        if meta.get('choices'):
            desc.additional_constraints = 'one of: ' + ', '.join(meta['choices'])
    elif isinstance(value, list):
        desc.type = ParameterType.PARAMETER_DOUBLE_ARRAY
    return desc


class ParamBinding(Generic[P]):
    """The node's parameters as one validated, immutable object, swapped on valid changes."""

    def __init__(self, node: Node, cls: type[P], prefix: str = '',
                 read_only: tuple[str, ...] = (),
                 on_change: Callable[[P, P], None] | None = None,
                 refuse_unknown: bool = True) -> None:
        """Declare and read ``cls``'s fields on ``node``.

        ``refuse_unknown``: a name given to the node that it has not declared by now (its
        own parameters come first, the binding last) is refused with ConfigError instead of
        ignored, as rclpy would; pass False when other parameters are declared later.
        """
        self._node = node
        self._cls = cls
        self._prefix = prefix
        self._on_change = on_change
        defaults = to_flat(cls(), prefix)
        fields = flat_fields(cls, prefix)
        values: dict[str, Any] = {}
        for name, default in defaults.items():
            desc = _descriptor(name, fields[name], default, name[len(prefix):] in read_only)
            if isinstance(default, list):
                # A list default may be empty, from which rclpy cannot infer the type:
                # declare it typed, then give it the default unless the launch set it.
                node.declare_parameter(name, Parameter.Type.DOUBLE_ARRAY, desc)
                try:
                    values[name] = list(node.get_parameter(name).value)
                except ParameterUninitializedException:
                    node.set_parameters([Parameter(name, Parameter.Type.DOUBLE_ARRAY, default)])
                    values[name] = list(default)
            else:
                node.declare_parameter(name, default, desc)
                values[name] = node.get_parameter(name).value
        self.value: P = from_flat(cls, values, prefix)
        if refuse_unknown:
            check_overrides(node)
        warn_misspelled_sections(node)
        self._names = set(defaults)
        node.add_on_set_parameters_callback(self._on_set)

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in params if p.name in self._names}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            candidate = from_flat(self._cls, changes, self._prefix, base=self.value)
            if self._on_change is not None:
                self._on_change(self.value, candidate)
        except HisControlError as exc:   # ConfigError, ModelError: refused with the reason
            return SetParametersResult(successful=False, reason=str(exc))
        self.value = candidate
        return SetParametersResult(successful=True)
