"""The FVI analysis path: run folder files, read back, redo the fit offline (his_fvi_analyze)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from his_control.analysis.fvi_report import (load_raw, main, points_from_raw, read_points_csv,
                                             write_results)
from his_control.core.errors import ModelError
from his_control.core.frf import FviParams, FviSession, run_on_rig
from his_control.core.model_io import load_model
from his_control.core.params import from_flat
from his_control.core.rig import RigSimulator, SimRigParams
from his_control.resources import config_path


@pytest.fixture(scope='module')
def session() -> FviSession:
    """A multisine identification of T0 on the rig (fast: 52 s of rig time)."""
    paper = load_model(config_path('models/paper_t0.yaml'))
    s = FviSession(FviParams(excitation='multisine'))
    run_on_rig(s, RigSimulator(SimRigParams(), paper.si()))
    assert s.state == 'done'
    return s


def test_run_folder_round_trips(session: FviSession, tmp_path: Path) -> None:
    paper = load_model(config_path('models/paper_t0.yaml'))
    params = from_flat(FviParams, {'excitation': 'multisine', 'model_units': 'paper'})
    res = write_results(tmp_path / 'run', session.points, params, paper, session)
    assert set(res.files) == {'points', 'params', 'raw', 'model', 'bode', 'report'}
    assert res.files['bode'].read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    model = load_model(res.files['model'])
    assert (model.input_unit, model.output_unit) == ('kN*m', 'deg')
    assert res.model is not None
    np.testing.assert_allclose(model.tf.num, res.model.tf.num, rtol=1e-15)
    assert model.extra['fit_points'] == 20 and model.extra['stable'] is True
    assert res.errors is not None and max(abs(v) for v in res.errors.values()) < 2.0
    assert 'b1' in res.files['report'].read_text()
    # points.csv holds every point at full precision.
    back = read_points_csv(res.files['points'])
    assert back == session.points
    # raw.npz re-estimates the very same points with the same estimator.
    again = points_from_raw(load_raw(res.files['raw']))
    assert len(again) == len(session.points)
    for a, b in zip(again, session.points):
        assert abs(a.g - b.g) <= 1e-12 * abs(b.g) and a.std == pytest.approx(b.std, rel=1e-9)
    doc = yaml.safe_load(res.files['params'].read_text())
    assert doc['fvi_sweep']['ros__parameters']['excitation'] == 'multisine'


@pytest.mark.parametrize('from_raw', [False, True])
def test_command_line_redoes_the_same_fit(session: FviSession, tmp_path: Path,
                                          from_raw: bool, capsys: pytest.CaptureFixture[str]
                                          ) -> None:
    params = FviParams(excitation='multisine')
    res = write_results(tmp_path / 'run', session.points, params, None, session)
    argv = [str(tmp_path / 'run'), '--units', 'paper', '--reference', 'models/paper_t0.yaml']
    assert main(argv + (['--from-raw'] if from_raw else [])) == 0
    out = load_model(tmp_path / 'run' / 'analysis' / 'model.yaml')
    assert res.fit is not None
    same = res.fit.to_model('kN*m', 'deg')
    np.testing.assert_allclose(np.r_[out.tf.num, out.tf.den], np.r_[same.tf.num, same.tf.den],
                               rtol=1e-9)
    assert 'Against the reference' in capsys.readouterr().out
    # A different order from the command line: 1 zero, 3 poles (an extra real pole).
    assert main([str(tmp_path / 'run'), '--den-order', '3', '--out',
                 str(tmp_path / 'third')]) == 0
    assert len(load_model(tmp_path / 'third' / 'model.yaml').tf.den) == 4


def test_bad_inputs_are_refused(tmp_path: Path, session: FviSession) -> None:
    bad = tmp_path / 'points.csv'
    bad.write_text('f_hz,re\n1.0,2.0\n')
    with pytest.raises(ModelError, match='missing column'):
        read_points_csv(bad)
    assert main([str(bad)]) == 2
    assert main([str(tmp_path / 'nothing_here.csv')]) == 2
    # Two points cannot fix four coefficients: files written, no model, exit code 1.
    res = write_results(tmp_path / 'few', session.points[:2], FviParams())
    assert res.model is None and 'model' not in res.files
    assert 'need at least 3 points' in res.files['report'].read_text()
    assert main([str(tmp_path / 'few')]) == 1
