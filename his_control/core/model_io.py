"""The project's one model file format (YAML), read and written everywhere a model is used.

::

    # roll moment -> roll angle
    num: [-97.64, 10630.0]     # highest power of s first
    den: [1.0, 1.547, 176.7]
    input_unit: kN*m           # one of INPUT_UNITS
    output_unit: deg           # one of OUTPUT_UNITS
    description: free text     # optional; any further keys (fit metrics, source) are kept

Models are stored in the units they were identified in; :meth:`PlantModel.si` gives the same
transfer function in rad per N·m, the units of every topic.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

from his_control.core.errors import ModelError
from his_control.core.lti import TransferFunction
from his_control.core.yaml_io import YamlError, load_yaml_file, load_yaml_text

#: Input units and their size in N·m.
INPUT_UNITS: dict[str, float] = {'N*m': 1.0, 'kN*m': 1000.0}
#: Output units and their size in rad.
OUTPUT_UNITS: dict[str, float] = {'rad': 1.0, 'deg': math.pi / 180.0}

_REQUIRED = ('num', 'den', 'input_unit', 'output_unit')


@dataclass(frozen=True)
class PlantModel:
    """A transfer function with the units of its input and output, and free metadata."""

    tf: TransferFunction
    input_unit: str = 'N*m'
    output_unit: str = 'rad'
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.input_unit not in INPUT_UNITS:
            raise ModelError(f'input_unit {self.input_unit!r} unknown; use one of '
                             f'{", ".join(INPUT_UNITS)}')
        if self.output_unit not in OUTPUT_UNITS:
            raise ModelError(f'output_unit {self.output_unit!r} unknown; use one of '
                             f'{", ".join(OUTPUT_UNITS)}')

    def si(self) -> TransferFunction:
        """The transfer function in SI units: rad per N·m."""
        return self.tf.scaled(OUTPUT_UNITS[self.output_unit] / INPUT_UNITS[self.input_unit])

    @staticmethod
    def from_si(tf_si: TransferFunction, input_unit: str = 'N*m', output_unit: str = 'rad',
                extra: Mapping[str, Any] | None = None) -> PlantModel:
        """Express an SI transfer function in the given units."""
        factor = INPUT_UNITS[input_unit] / OUTPUT_UNITS[output_unit]
        return PlantModel(tf_si.scaled(factor), input_unit, output_unit, dict(extra or {}))


def model_from_mapping(doc: Any, source: str = 'model') -> PlantModel:
    """Check and convert a parsed YAML mapping; every refusal names the key and the reason."""
    if not isinstance(doc, Mapping):
        raise ModelError(f'{source}: expected a mapping with keys {", ".join(_REQUIRED)}')
    missing = [k for k in _REQUIRED if k not in doc]
    if missing:
        raise ModelError(f'{source}: missing key(s) {", ".join(missing)}')
    for key in ('num', 'den'):
        value = doc[key]
        if not isinstance(value, list) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise ModelError(f'{source}: {key} must be a list of numbers, got '
                             f'{describe(value)}')
    try:
        tf = TransferFunction.from_coefficients(doc['num'], doc['den'])
    except ModelError as exc:
        raise ModelError(f'{source}: {exc}') from None
    for key, table in (('input_unit', INPUT_UNITS), ('output_unit', OUTPUT_UNITS)):
        if not isinstance(doc[key], str) or doc[key] not in table:
            raise ModelError(f'{source}: {key} {describe(doc[key])} unknown; use one of '
                             f'{", ".join(table)}')
    extra = {k: v for k, v in doc.items() if k not in _REQUIRED}
    try:
        return PlantModel(tf, doc['input_unit'], doc['output_unit'], extra)
    except ModelError as exc:
        raise ModelError(f'{source}: {exc}') from None


def describe(value: Any) -> str:
    """A short description of a parsed value for a refusal: never the value itself when
    it could be long (a refusal must not echo a hostile document)."""
    if isinstance(value, (list, tuple)):
        kinds = sorted({type(v).__name__ for v in value})
        return f'a list of {len(value)} item(s) ({", ".join(kinds) or "empty"})'
    if isinstance(value, Mapping):
        return f'a mapping of {len(value)} key(s)'
    text = repr(value)
    return text if len(text) <= 40 else f'{type(value).__name__} of {len(text)} characters'


def load_model(path: str | Path) -> PlantModel:
    """Read a model file; a missing, unreadable or malformed file raises ModelError.

    Read with the bounded loader (:mod:`his_control.core.yaml_io`): size, alias expansion
    and nesting are limited, and no refusal echoes the file.
    """
    path = Path(path)
    try:
        doc = load_yaml_file(path)
    except YamlError as exc:
        raise ModelError(f'cannot read model file {path}: {exc}') from None
    return model_from_mapping(doc, str(path))


def model_from_text(text: str | bytes, source: str = 'model') -> PlantModel:
    """A model from the text of a model file (one stored in a bag, say); ModelError."""
    try:
        doc = load_yaml_text(text)
    except YamlError as exc:
        raise ModelError(f'{source}: {exc}') from None
    return model_from_mapping(doc, source)


def dump_model(model: PlantModel, path: str | Path, description: str | None = None) -> None:
    """Write a model file that :func:`load_model` reads back exactly (repr-precise floats)."""
    doc: dict[str, Any] = {}
    if description is not None:
        doc['description'] = description
    doc.update({'num': list(model.tf.num), 'den': list(model.tf.den),
                'input_unit': model.input_unit, 'output_unit': model.output_unit})
    for key, value in model.extra.items():
        if key not in doc:
            doc[key] = value
    Path(path).write_text(yaml.safe_dump(doc, sort_keys=False))
