"""The bounded YAML loader (issue 13): hostile documents are refused at once, in one line.

Billion laughs, deep nesting and huge files are refused by every loader of the package (model
files, parameter files, a model stored in a bag, a bag's metadata.yaml) and by the tools, with
a one-line reason that never echoes the document.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from his_control.core.errors import ConfigError, ModelError
from his_control.core.model_io import load_model, model_from_text
from his_control.core.params import load_node_yaml
from his_control.core.yaml_io import (MAX_BYTES, YamlError, load_yaml_file, load_yaml_text)
from his_control.recording.bag_reader import read_bag
from his_control.recording.playback import offered_reliability_durability

ROOT = Path(__file__).resolve().parents[2]
STEP = ROOT / 'bags' / 'reference' / 'passive_step'
UNITS = 'input_unit: N*m\noutput_unit: rad\n'


def laughs(levels: int = 9, width: int = 9, key: str = 'num') -> str:
    """``key`` aliased to ``width ** levels`` strings in ``levels + 1`` short lines."""
    text = 'a0: &a0 [' + ', '.join(['lol'] * width) + ']\n'
    for i in range(1, levels + 1):
        text += f'a{i}: &a{i} [' + ', '.join([f'*a{i - 1}'] * width) + ']\n'
    return text + f'{key}: *a{levels}\n'


def deep(n: int = 50_000) -> str:
    return 'num: ' + '[' * n + '1.0' + ']' * n + '\nden: [1.0, 2.0]\n' + UNITS


def short_one_line(text: str) -> str:
    assert '\n' not in text and len(text) < 400, text[:400]
    assert 'lol' not in text, 'the refusal must not echo the document'
    return text


@pytest.mark.parametrize('text,words', [
    (laughs(), ('expands to more than',)),
    # 10^6 nodes: small enough for the old loader to build, whose refusal echoed them all.
    (laughs(levels=6, width=10), ('expands to more than',)),
    (deep(), ('nested deeper than',)),
    ('a: &x 1.0\nb: [' + ', '.join(['*x'] * 5000) + ']\n', ('more than', 'alias')),
])
def test_hostile_documents_are_refused_by_the_model_loader(tmp_path: Path, text: str,
                                                           words: tuple[str, ...]) -> None:
    path = tmp_path / 'model.yaml'
    path.write_text(text + ('den: [1.0, 2.0]\n' + UNITS if 'den:' not in text else ''))
    with pytest.raises(ModelError) as err:
        load_model(path)
    message = short_one_line(str(err.value))
    assert str(path) in message
    for word in words:
        assert word in message, message


def test_a_huge_model_file_is_refused_before_it_is_read(tmp_path: Path) -> None:
    path = tmp_path / 'huge.yaml'
    # Valid YAML of 60 MB: the old loader parsed it for minutes.
    with open(path, 'w') as f:
        f.write('num: [1.0]\nden: [1.0, 2.0]\n' + UNITS + 'description: "')
        chunk = 'x' * 1_000_000
        for _ in range(60):
            f.write(chunk)
        f.write('"\n')
    with pytest.raises(ModelError) as err:
        load_model(path)
    message = short_one_line(str(err.value))
    assert f'{path.stat().st_size} bytes' in message and str(MAX_BYTES) in message
    # Just under the limit, valid: loaded.
    path.write_text('num: [1.0]\nden: [1.0, 2.0]\n' + UNITS + 'description: "'
                    + 'x' * (MAX_BYTES - 200) + '"\n')
    assert load_model(path).tf.den == (1.0, 2.0)


@pytest.mark.parametrize('text', [laughs(key='sim_rig'), 'sim_rig:\n  ros__parameters:\n'
                                  '    x: ' + '[' * 50_000 + ']' * 50_000 + '\n'])
def test_hostile_parameter_files_are_refused(tmp_path: Path, text: str) -> None:
    path = tmp_path / 'params.yaml'
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_node_yaml(path, 'sim_rig')
    message = short_one_line(str(err.value))
    assert message.startswith(f'cannot read parameter file {path}: refused')


def test_model_text_stored_in_a_bag_is_bounded() -> None:
    with pytest.raises(ModelError) as err:
        model_from_text(laughs() + 'den: [1.0, 2.0]\n' + UNITS, 'bag: model m.yaml')
    assert short_one_line(str(err.value)).startswith('bag: model m.yaml: refused')
    assert model_from_text('num: [2.0]\nden: [1.0, 3.0]\n' + UNITS).tf.num == (2.0,)


def test_bag_metadata_billion_laughs_is_one_damage_line(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    shutil.copytree(STEP, bag)
    (bag / 'metadata.yaml').write_text(laughs(key='rosbag2_bagfile_information'))
    data = read_bag(bag)
    assert data.messages, 'the .mcap files are read instead'
    lines = [str(d) for d in data.damage if 'metadata.yaml' in str(d)]
    assert len(lines) == 1 and 'expands to more than' in lines[0], data.damage
    short_one_line(lines[0])
    assert offered_reliability_durability(laughs()) == ('reliable', 'volatile')


def test_parser_messages_cut_quoted_fragments() -> None:
    with pytest.raises(YamlError) as err:
        load_yaml_text('x: *' + 'lol' * 10_000 + '\n')
    message = str(err.value)
    assert message == ("not valid YAML: line 1, column 4: found undefined alias "
                       f"'{('lol' * 10)[:24]}...'")
    with pytest.raises(YamlError, match='not text'):
        load_yaml_text(b'\x89PNG\r\n\x1a\n\x00\x00\x00')


def test_ordinary_documents_load_as_with_safe_load(tmp_path: Path) -> None:
    text = 'a: &a [1, 2.5, {b: c}]\nb: *a\nc: !!float 3\nd: null\n'
    assert load_yaml_text(text) == {'a': [1, 2.5, {'b': 'c'}], 'b': [1, 2.5, {'b': 'c'}],
                                    'c': 3.0, 'd': None}
    with pytest.raises(YamlError, match='could not determine a constructor'):
        load_yaml_text('!!python/object/apply:os.system ["true"]\n')
    for config in sorted((ROOT / 'config').rglob('*.yaml')):
        assert load_yaml_file(config), config
    with pytest.raises(YamlError, match='No such file'):
        load_yaml_file(tmp_path / 'missing.yaml')


def test_lqr_design_on_a_billion_laughs_model_is_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from his_control.analysis.lqr_design import main
    path = tmp_path / 'model.yaml'
    path.write_text(laughs() + 'den: [1.0, 2.0]\n' + UNITS)
    assert main(['--model', str(path), '--out', str(tmp_path / 'out')]) == 2
    captured = capsys.readouterr()
    assert captured.out == '' and not (tmp_path / 'out').exists()
    line = short_one_line(captured.err.strip())
    assert line.startswith('his_lqr_design: cannot read model file') and 'refused' in line
