"""The model file format: units, round trip, and clear refusals of malformed files."""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from his_control.core.errors import ModelError
from his_control.core.lti import TransferFunction
from his_control.core.model_io import PlantModel, dump_model, load_model
from his_control.resources import config_path


def test_paper_model_in_si() -> None:
    model = load_model(config_path('models/paper_t0.yaml'))
    assert model.tf.num == (-97.64, 10630.0)
    si = model.si()
    # deg per kN*m -> rad per N*m: factor (pi / 180) / 1000.
    assert si.dc_gain() == pytest.approx(10630.0 / 176.7 * math.pi / 180.0 / 1000.0, rel=1e-12)
    assert si.den == model.tf.den


def test_round_trip(tmp_path: Path) -> None:
    tf = TransferFunction.from_coefficients([0.1234567891234, 3.0], [1.0, 0.3333333333, 7.0])
    model = PlantModel(tf, 'N*m', 'rad', {'fit_error': 0.0123})
    path = tmp_path / 'm.yaml'
    dump_model(model, path, description='test')
    back = load_model(path)
    assert back.tf == tf
    assert back.extra['fit_error'] == 0.0123
    assert back.extra['description'] == 'test'


def test_from_si_inverts_si() -> None:
    tf = TransferFunction.from_coefficients([-1.7e-3, 0.19], [1.0, 1.5, 170.0])
    back = PlantModel.from_si(tf, 'kN*m', 'deg').si()
    assert back.num == pytest.approx(tf.num, rel=1e-12)


@pytest.mark.parametrize('text,match', [
    ('num: [1.0]\nden: [1.0, 2.0]\ninput_unit: N*m\n', 'missing key.*output_unit'),
    ('num: [a, b]\nden: [1.0, 2.0]\ninput_unit: N*m\noutput_unit: rad\n', 'list of numbers'),
    ('num: 1.0\nden: [1.0, 2.0]\ninput_unit: N*m\noutput_unit: rad\n', 'list of numbers'),
    ('num: [1.0, 2.0, 3.0]\nden: [1.0, 2.0]\ninput_unit: N*m\noutput_unit: rad\n', 'improper'),
    ('num: [1.0]\nden: [1.0, 2.0]\ninput_unit: lbf*ft\noutput_unit: rad\n', 'input_unit'),
    ('num: [1.0]\nden: [1.0, 2.0]\ninput_unit: N*m\noutput_unit: grad\n', 'output_unit'),
    ('num: [1.0\nden: [1.0, 2.0]\n', 'not valid YAML'),
    ('- 1\n- 2\n', 'expected a mapping'),
])
def test_malformed_files_are_refused_with_the_reason(tmp_path: Path, text: str,
                                                     match: str) -> None:
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ModelError, match=match):
        load_model(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match='cannot read model file'):
        load_model(tmp_path / 'nope.yaml')
