"""Declare a parameter dataclass as ROS parameters (descriptors, ranges) and keep it current.

:class:`ParamBinding` declares every field of a :class:`his_control.core.params.Params`
subclass on a node, builds the object from the values the node was started with (YAML, launch
overrides), and revalidates every change at run time: an invalid change is refused with the
reason (``ros2 param set`` prints it) and nothing changes. A name given to the node at start
that it does not declare (a typo in the parameter file) is refused too: rclpy would ignore it.

The descriptors tell the truth (``ros2 param describe``): a field marked ``read_only`` (or in
a group marked so) takes effect only at start and is declared read-only; ranges are exactly
what the dataclass accepts, open bounds included. A value arrives from ``ros2 param set`` /
``load`` in the type its text suggests: an integer list or an empty list (``[]`` in a dump)
for a double list is converted before rclpy checks the type.
``use_sim_time`` is made read-only: switched at run time it stops the node clock.
"""
from __future__ import annotations

import array
import dataclasses
import difflib
import math
import sys
from typing import Any, Callable, Generic, Mapping, TypeVar

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.exceptions import InvalidParameterValueException, ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from his_control.core.errors import ConfigError, HisControlError
from his_control.core.params import (Params, flat_fields, from_flat, misspelled_sections,
                                     read_only_names, to_flat)
from his_control.core.rig_description import load_rig, rig_defaults
from his_control.core.yaml_io import YamlError, load_yaml_file
from his_control.resources import config_path

P = TypeVar('P', bound=Params)

_BIG = sys.float_info.max
_INT_MIN, _INT_MAX = -(1 << 63), (1 << 63) - 1
_SIM_TIME = 'use_sim_time'
_ARRAY_TYPES = (Parameter.Type.BOOL_ARRAY, Parameter.Type.INTEGER_ARRAY,
                Parameter.Type.DOUBLE_ARRAY, Parameter.Type.STRING_ARRAY,
                Parameter.Type.BYTE_ARRAY)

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


def _bound_text(meta: Mapping[str, Any]) -> str:
    """The range in words, for an open bound the descriptor's numbers cannot say exactly."""
    lo, hi = meta.get('lo'), meta.get('hi')
    if lo is None or not meta.get('lo_open'):
        return ''
    return f' (> {lo:g}' + (f', <= {hi:g})' if hi is not None else ')')


def field_descriptor(name: str, f: dataclasses.Field[Any], value: Any,
                     read_only: bool) -> ParameterDescriptor:
    """The descriptor of the parameter ``name`` (field ``f``, default ``value``).

    Ranges say exactly what the dataclass accepts: an open lower bound (``lo_open``: value
    > lo) starts at the next number above ``lo`` (the next float, or lo + 1), and the
    description adds it in words (``ros2 param describe`` prints the float as 5e-324).
    """
    meta = f.metadata
    desc = ParameterDescriptor(name=name, description=meta.get('description', ''),
                               read_only=read_only or bool(meta.get('read_only')))
    lo, hi = meta.get('lo'), meta.get('hi')
    if isinstance(value, bool):
        desc.type = ParameterType.PARAMETER_BOOL
    elif isinstance(value, float):
        desc.type = ParameterType.PARAMETER_DOUBLE
        if lo is not None or hi is not None:
            low = -_BIG if lo is None else float(lo)
            if lo is not None and meta.get('lo_open'):
                low = math.nextafter(low, math.inf)
            desc.floating_point_range = [FloatingPointRange(
                from_value=low, to_value=float(hi) if hi is not None else _BIG, step=0.0)]
            desc.description += _bound_text(meta)
    elif isinstance(value, int):
        desc.type = ParameterType.PARAMETER_INTEGER
        if lo is not None or hi is not None:
            low = _INT_MIN if lo is None else int(math.floor(lo)) + 1 if meta.get('lo_open') \
                else int(math.ceil(lo))
            high = _INT_MAX if hi is None else int(math.floor(hi))
            desc.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
    elif isinstance(value, str):
        desc.type = ParameterType.PARAMETER_STRING
        if meta.get('choices'):
            desc.additional_constraints = 'one of: ' + ', '.join(meta['choices'])
    elif isinstance(value, list):
        desc.type = ParameterType.PARAMETER_DOUBLE_ARRAY
        desc.additional_constraints = 'a list of finite numbers (may be empty)'
    return desc


def descriptors(cls: type[Params], prefix: str = '',
                read_only: tuple[str, ...] = ()) -> dict[str, ParameterDescriptor]:
    """The descriptor of every parameter of ``cls``, by dotted name (what the binding
    declares). ``read_only``: more names (without ``prefix``) to declare read-only."""
    defaults = to_flat(cls(), prefix)
    fields = flat_fields(cls, prefix)
    frozen = read_only_names(cls, prefix) | {prefix + n for n in read_only}
    return {name: field_descriptor(name, fields[name], default, name in frozen)
            for name, default in defaults.items()}


def _coerced(param: Parameter, declared: int) -> Parameter:
    """``param`` as a double list where one was declared and nothing is lost: an integer
    list (``ros2 param set N q "[1, 1, 1000, 1000000]"``), and an empty list of any type (an
    empty list's type is lost on the way: ``ros2 param load`` sends a dumped ``[]`` as a
    bool array). Anything else unchanged: rclpy refuses a wrong type with the reason (an
    integer for a double too, as in any ROS node)."""
    kind = param.type_
    if declared == ParameterType.PARAMETER_DOUBLE_ARRAY and kind in _ARRAY_TYPES:
        values = list(param.value)
        if kind == Parameter.Type.INTEGER_ARRAY or not values:
            return Parameter(param.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in values])
    return param


def _plain(value: Any) -> Any:
    """A parameter value as the dataclasses take it: arrays (rclpy hands a set double
    array over as ``array.array``) as lists."""
    if isinstance(value, (array.array, tuple)):
        return list(value)
    return value


def _explain_refusal(node: Node, cls: type[Params], prefix: str, name: str) -> None:
    """ConfigError with the dataclass's reason for a start value rclpy refused by the
    descriptor's range (its own message names the range, an open bound as 5e-324)."""
    overrides = getattr(node, '_parameter_overrides', {}) or {}
    given = overrides.get(name)
    if given is not None:
        from_flat(cls, {name: _plain(given.value)}, prefix)   # raises with the reason


def protect_sim_time(node: Node) -> None:
    """Declare ``use_sim_time`` read-only on ``node``: it is given at start or not at all.

    Switched at run time (with no /clock) every stamp becomes 0 and every timer on the node
    clock stops: commands stamped 0 that the rig refuses, /diagnostics silent.
    """
    if not node.has_parameter(_SIM_TIME) or node.describe_parameter(_SIM_TIME).read_only:
        return
    node.set_descriptor(_SIM_TIME, ParameterDescriptor(
        type=ParameterType.PARAMETER_BOOL, read_only=True,
        description='run on /clock (sim time); set at start only'))


class ParamBinding(Generic[P]):
    """The node's parameters as one validated, immutable object, swapped on valid changes."""

    def __init__(self, node: Node, cls: type[P], prefix: str = '',
                 read_only: tuple[str, ...] = (),
                 on_change: Callable[[P, P], None] | None = None,
                 refuse_unknown: bool = True, rig_node: str | None = None) -> None:
        """Declare and read ``cls``'s fields on ``node``.

        ``refuse_unknown``: a name given to the node that it has not declared by now (its
        own parameters come first, the binding last) is refused with ConfigError instead of
        ignored, as rclpy would; pass False when other parameters are declared later.
        ``rig_node``: the node models the rig (a key of
        :data:`his_control.core.rig_description.RIG_PARAMETERS`): its ``rig_file`` field is
        declared and read first, and the rig constants it names are the defaults of the
        parameters that the node's own file or ``-p`` does not set.
        """
        self._node = node
        self._cls = cls
        self._prefix = prefix
        self._on_change = on_change
        defaults = to_flat(cls(), prefix)
        descs = descriptors(cls, prefix, read_only)
        if rig_node is not None:
            name = prefix + 'rig_file'
            node.declare_parameter(name, defaults[name], descs[name])
            rig_file = str(node.get_parameter(name).value)
            defaults.update(rig_defaults(rig_node, load_rig(config_path(rig_file))))
        values: dict[str, Any] = {}
        for name, default in defaults.items():
            desc = descs[name]
            if node.has_parameter(name):        # rig_file, declared above
                values[name] = _plain(node.get_parameter(name).value)
                continue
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
                try:
                    node.declare_parameter(name, default, desc)
                except InvalidParameterValueException:
                    _explain_refusal(node, cls, prefix, name)
                    raise
                values[name] = _plain(node.get_parameter(name).value)
        self.value: P = from_flat(cls, values, prefix)
        if refuse_unknown:
            check_overrides(node)
        warn_misspelled_sections(node)
        self._names = set(defaults)
        self._types = {name: descs[name].type for name in defaults}
        protect_sim_time(node)
        node.add_pre_set_parameters_callback(self._coerce)
        node.add_on_set_parameters_callback(self._on_set)

    def _coerce(self, params: list[Parameter]) -> list[Parameter]:
        return [_coerced(p, self._types[p.name]) if p.name in self._types else p
                for p in params]

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name: _plain(p.value) for p in params if p.name in self._names}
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
