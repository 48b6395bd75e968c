"""his_model_promote (issue 16): an identified model copied into a config folder's models/
under a versioned name with its provenance, and named by the estimator's and the controller's
parameter files; every refusal leaves the folder as it was. Always on copies of config/."""
from __future__ import annotations

import hashlib
import json
import re
import shutil
from pathlib import Path

import pytest

from his_control.analysis import model_promote
from his_control.analysis.lqr_design import TO_PAPER
from his_control.analysis.model_promote import default_config_dir, edit_model_line, main
from his_control.core import paper
from his_control.core.lti import TransferFunction
from his_control.core.model_io import PlantModel, dump_model, load_model
from his_control.core.rig_description import load_node_config
from his_control.resources import config_path
from his_control.sim.iio_device import chmod_blocks_access

REPO_CONFIG = Path(__file__).resolve().parents[2] / 'config'
NODES = {'roll_estimator': 'roll_estimator.yaml', 'lqr_controller': 'lqr_controller.yaml'}


@pytest.fixture
def share(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A copy of config/ in <tmp>/share/config, the nodes' first share folder; the working
    folder elsewhere (a relative model_file is looked up there first)."""
    shutil.copytree(REPO_CONFIG, tmp_path / 'share' / 'config')
    monkeypatch.setenv('HIS_CONTROL_SHARE', str(tmp_path / 'share'))
    (tmp_path / 'cwd').mkdir()
    monkeypatch.chdir(tmp_path / 'cwd')
    return tmp_path / 'share'


def _fvi_model(path: Path, b0: float = 10650.0, den: tuple[float, ...] = (1.0, 1.55, 176.5)
               ) -> Path:
    """A model file as fvi_sweep writes one (deg per kN*m, with its fit's summary)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    model = PlantModel(TransferFunction.from_coefficients([-98.1, b0], list(den)), 'kN*m',
                       'deg', {'fit_rms_rel_error': 0.0039, 'fit_max_rel_error': 0.0095,
                               'fit_points': 20, 'fit_orders': [1, 2],
                               'natural_frequencies_hz': [2.11], 'damping': [0.058],
                               'source': 'fvi_sweep', 'excitation': 'multisine'})
    dump_model(model, path, description='identified by FVI (multisine, 20 points)')
    return path


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob('*'))
            if p.is_file()}


def _changed_lines(before: str, after: str) -> list[tuple[str, str]]:
    a, b = before.splitlines(), after.splitlines()
    assert len(a) == len(b)
    return [(x, y) for x, y in zip(a, b) if x != y]


def test_promotion_copies_the_model_with_its_provenance_and_points_the_nodes_at_it(
        share: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = share / 'config'
    source = _fvi_model(tmp_path / 'run' / 'fvi' / '20261221_101010' / 'model.yaml')
    before = {f: (cfg / f).read_text() for f in NODES.values()}
    assert main([str(source), '--config', str(cfg)]) == 0
    out = capsys.readouterr()
    assert out.err == '' and f'write {cfg / "models" / "identified_v1.yaml"}' in out.out
    promoted = cfg / 'models' / 'identified_v1.yaml'
    model, original = load_model(promoted), load_model(source)
    assert model.tf == original.tf
    assert (model.input_unit, model.output_unit) == ('kN*m', 'deg')
    prov = model.extra['provenance']
    assert prov['source'] == str(source.resolve())
    assert prov['sha256'] == hashlib.sha256(source.read_bytes()).hexdigest()
    assert re.fullmatch(r'\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ', prov['promoted_utc'])
    assert prov['his_control_version'] == model_promote.__version__
    assert prov['fit']['rms_rel_error'] == 0.0039 and prov['fit']['orders'] == [1, 2]
    text = promoted.read_text()
    assert text.startswith('# Promoted by his_model_promote') and '&' not in text
    for node, filename in NODES.items():
        path = cfg / filename
        assert (cfg / f'{filename}.bak_1').read_text() == before[filename]
        (old, new), = _changed_lines(before[filename], path.read_text())
        assert old.split('#')[1:] == new.split('#')[1:], 'the comment is kept'
        assert new.split('#')[0].split() == ['model_file:', 'models/identified_v1.yaml']
        # What the node runs with, resolved as the node resolves it.
        values = load_node_config(path, node)
        assert values['model_file'] == 'models/identified_v1.yaml'
        assert config_path(values['model_file']).resolve() == promoted.resolve()
    assert 'note:' not in out.out, 'found by the nodes: nothing to say'


def test_a_second_promotion_makes_v2_and_keeps_v1(share: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    cfg = share / 'config'
    first = _fvi_model(tmp_path / 'a' / 'model.yaml')
    second = _fvi_model(tmp_path / 'b' / 'model.yaml', b0=10600.0)
    assert main([str(first), '--config', str(cfg)]) == 0
    v1 = (cfg / 'models' / 'identified_v1.yaml').read_bytes()
    after_first = {f: (cfg / f).read_text() for f in NODES.values()}
    assert main([str(second), '--config', str(cfg)]) == 0
    assert (cfg / 'models' / 'identified_v1.yaml').read_bytes() == v1
    assert load_model(cfg / 'models' / 'identified_v2.yaml').tf == load_model(second).tf
    for node, filename in NODES.items():
        assert (cfg / f'{filename}.bak_2').read_text() == after_first[filename]
        assert (cfg / f'{filename}.bak_1').read_text() == (REPO_CONFIG / filename).read_text()
        assert load_node_config(cfg / filename, node)['model_file'] == \
            'models/identified_v2.yaml'
    # The same source again: v3, said to be the same as v2.
    capsys.readouterr()
    assert main([str(second), '--config', str(cfg)]) == 0
    assert 'note: identified_v2.yaml holds the same source' in capsys.readouterr().out
    assert sorted(p.name for p in (cfg / 'models').iterdir()) == [
        'identified_v1.yaml', 'identified_v2.yaml', 'identified_v3.yaml', 'paper_t0.yaml']


def test_a_run_folder_gives_its_open_loop_model(share: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    cfg = share / 'config'
    run = tmp_path / 'report'
    open_loop = _fvi_model(run / 'fvi' / '20261221_100000' / 'model.yaml')
    closed = PlantModel.from_si(paper.T_MODERATE.scaled(1.0 / TO_PAPER), 'kN*m', 'deg')
    (run / 'fvi' / '20261221_100500').mkdir()
    dump_model(closed, run / 'fvi' / '20261221_100500' / 'model.yaml')
    (run / 'fvi' / '20261221_100400').mkdir()       # an aborted sweep: no model
    # Without results.json there is no telling which is the open loop's.
    assert main([str(run), '--config', str(cfg), '--dry-run']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '2 models' in err[0] and 'give its model.yaml' in err[0]
    tf = load_model(open_loop).si().scaled(TO_PAPER)
    (run / 'results.json').write_text(json.dumps(
        {'identified': {'num': list(tf.num), 'den': list(tf.den)}}))
    assert main([str(run), '--config', str(cfg)]) == 0
    prov = load_model(cfg / 'models' / 'identified_v1.yaml').extra['provenance']
    assert prov['source'] == str(open_loop.resolve())
    # An FVI result folder names its model.yaml.
    assert main([str(open_loop.parent), '--config', str(cfg)]) == 0
    assert (cfg / 'models' / 'identified_v2.yaml').is_file()


def test_a_run_folder_with_a_manifest_gives_the_model_its_report_used(
        share: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from his_control.analysis.run_report import RunManifest
    cfg = share / 'config'
    run = tmp_path / 'run'
    run.mkdir()
    m = RunManifest('sim')
    first = m.new_stage('fvi', 'open-loop')
    again = m.new_stage('fvi', 'open-loop')
    closed = m.new_stage('fvi', 'moderate closed-loop', preset='moderate')
    for s, stamp in ((first, '100000'), (again, '100400'), (closed, '100500')):
        s.status, s.model = 'done', f'fvi/20261221_{stamp}/model.yaml'
        _fvi_model(run / s.model, b0=10600.0 + int(stamp[2:4]))
    m.save(run)
    # The newest open-loop stage's model, as fitted again from its bag when that is there.
    from_bag = _fvi_model(run / 'fvi_from_bags' / again.name / 'model.yaml', b0=10604.5)
    assert model_promote.find_model(run) == from_bag
    from_bag.unlink()
    assert model_promote.find_model(run) == run / again.model
    again.status = 'failed: interrupted'
    m.save(run)
    assert model_promote.find_model(run) == run / first.model
    for s in (first, again):
        s.status = 'failed: interrupted'
    m.save(run)
    assert main([str(run), '--config', str(cfg), '--dry-run']) == 2
    assert 'no finished open-loop sweep' in capsys.readouterr().err


def _no_such_line(cfg: Path) -> None:
    path = cfg / 'lqr_controller.yaml'
    path.write_text(path.read_text().replace('    model_file:', '    # model_file:'))


def _two_lines(cfg: Path) -> None:
    path = cfg / 'roll_estimator.yaml'
    path.write_text(path.read_text() + 'other_node:\n  ros__parameters:\n'
                    '    model_file: models/paper_t0.yaml\n')


@pytest.mark.parametrize('case, reason', [
    ('not yaml', 'model refused'),
    ('missing key', 'missing key(s) den'),
    ('unstable', 'unstable model (2 pole(s) with Re >= 0'),
    ('biproper', 'the controller cannot design on the model (moderate): LQR design needs a '
                 'strictly proper plant'),
    ('bad preset', 'config folder'),
    ('no estimator file', 'has no roll_estimator.yaml'),
    ('no model_file line', 'no "model_file: <path>" line to edit'),
    ('two model_file lines', '2 "model_file:" lines where exactly one is edited'),
    ('read-only', 'is read-only: nothing promoted'),
    ('no such source', 'no such file or folder'),
])
def test_refusals_leave_the_config_folder_as_it_was(
        share: Path, tmp_path: Path, case: str, reason: str,
        capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = share / 'config'
    source = _fvi_model(tmp_path / 'src' / 'model.yaml')
    if case == 'not yaml':
        source.write_text('num: [1.0, 2.0\nden: {')
    elif case == 'missing key':
        source.write_text('num: [1.0]\ninput_unit: N*m\noutput_unit: rad\n')
    elif case == 'unstable':
        _fvi_model(source, den=(1.0, -1.55, 176.5))
    elif case == 'biproper':
        source.write_text('num: [1.0, 1.0]\nden: [1.0, 2.0]\ninput_unit: N*m\n'
                          'output_unit: rad\n')
    elif case == 'bad preset':
        path = cfg / 'lqr_controller.yaml'
        path.write_text(path.read_text().replace('preset: moderate ', 'preset: gentle   '))
    elif case == 'no estimator file':
        (cfg / 'roll_estimator.yaml').unlink()
    elif case == 'no model_file line':
        _no_such_line(cfg)
    elif case == 'two model_file lines':
        _two_lines(cfg)
    elif case == 'read-only':
        if chmod_blocks_access(tmp_path):
            cfg.chmod(0o555)
        else:   # root: chmod does not stop it; what a read-only mount answers (EROFS)
            monkeypatch.setattr(model_promote, '_writable', lambda p: Path(p) != cfg)
    elif case == 'no such source':
        source = tmp_path / 'nowhere' / 'model.yaml'
    before = _snapshot(cfg)
    try:
        assert main([str(source), '--config', str(cfg)]) == 2
    finally:
        cfg.chmod(0o755)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('his_model_promote: '), err
    assert reason in err[0]
    assert _snapshot(cfg) == before


def test_dry_run_writes_nothing(share: Path, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    cfg = share / 'config'
    before = _snapshot(cfg)
    assert main([str(_fvi_model(tmp_path / 'm.yaml')), '--config', str(cfg), '--dry-run']) == 0
    out = capsys.readouterr().out
    assert f'would write {cfg / "models" / "identified_v1.yaml"}' in out
    assert 'would back up roll_estimator.yaml as roll_estimator.yaml.bak_1' in out
    assert _snapshot(cfg) == before


def test_the_default_is_the_source_config_folder(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    assert default_config_dir() == REPO_CONFIG
    before = _snapshot(REPO_CONFIG)
    assert main([str(_fvi_model(tmp_path / 'm.yaml')), '--dry-run']) == 0
    assert f'would write {REPO_CONFIG / "models"}/identified_v' in capsys.readouterr().out
    assert _snapshot(REPO_CONFIG) == before


def test_a_folder_the_nodes_do_not_look_in_is_said(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / 'config'
    shutil.copytree(REPO_CONFIG, cfg)
    monkeypatch.delenv('HIS_CONTROL_SHARE', raising=False)
    monkeypatch.chdir(tmp_path)
    assert main([str(_fvi_model(tmp_path / 'm.yaml')), '--config', str(cfg)]) == 0
    notes = [line for line in capsys.readouterr().out.splitlines() if 'note:' in line]
    assert len(notes) == 1 and f'HIS_CONTROL_SHARE={tmp_path}' in notes[0]
    assert f'the working folder {cfg}' in notes[0]


def test_a_model_of_another_order_is_said(share: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    source = tmp_path / 'first_order.yaml'
    source.write_text('num: [0.5]\nden: [1.0, 2.0]\ninput_unit: N*m\noutput_unit: rad\n')
    assert main([str(source), '--config', str(share / 'config')]) == 0
    notes = [line for line in capsys.readouterr().out.splitlines() if 'note:' in line]
    assert notes == ['his_model_promote: note: the model has 1 pole(s), the one it replaces '
                     'had another number (roll_estimator.yaml 2, lqr_controller.yaml 2): '
                     'restart the nodes (a running lqr_controller refuses a model of another '
                     'order)']


def test_edit_model_line_keeps_quotes_comments_and_line_endings() -> None:
    text = 'n:\r\n  ros__parameters:\r\n    model_file: "a/b.yaml"      # the plant\r\n'
    new, old, line = edit_model_line(text, 'models/identified_v12.yaml', 'f')
    assert (old, line) == ('a/b.yaml', 3)
    assert new == ('n:\r\n  ros__parameters:\r\n'
                   '    model_file: models/identified_v12.yaml # the plant\r\n')
    new, _, _ = edit_model_line('x:\n  model_file: m.yaml\n', 'models/v.yaml', 'f')
    assert new == 'x:\n  model_file: models/v.yaml\n'


def test_load_model_accepts_a_provenance_mapping(tmp_path: Path) -> None:
    path = tmp_path / 'm.yaml'
    path.write_text((REPO_CONFIG / 'models' / 'paper_t0.yaml').read_text() +
                    'provenance:\n  source: /x/model.yaml\n  sha256: abc\n'
                    '  fit: {rms_rel_error: 0.01}\n')
    model = load_model(path)
    assert model.tf == paper.T0 and model.extra['provenance']['fit'] == {'rms_rel_error': 0.01}
