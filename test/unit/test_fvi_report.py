"""The FVI analysis path: run folder files, read back, redo the fit offline (his_fvi_analyze)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from his_control.analysis.fvi_report import (load_raw, main, points_from_raw, read_points_csv,
                                             write_results)
from his_control.core.errors import ModelError
from his_control.core.fvi import FviParams, FviSession
from his_control.core.model_io import load_model
from his_control.core.params import from_flat
from his_control.resources import config_path
from his_control.sim.fvi_harness import run_on_rig
from his_control.sim.rig import RigSimulator, SimRigParams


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
    # Two points cannot fix four coefficients: files written, no model.
    res = write_results(tmp_path / 'few', session.points[:2], FviParams())
    assert res.model is None and 'model' not in res.files
    assert 'need at least 3 points' in res.files['report'].read_text()
    assert 'need at least 3 points' in res.refused
    # The tool: unusable input exits 2 (it was 1) and writes no folder (issue 13).
    assert main([str(tmp_path / 'few')]) == 2
    assert not (tmp_path / 'few' / 'analysis').exists()


# --- issue 13: results never overwritten, refused models, unusable points -------------------

def snapshot(folder: Path) -> dict[str, tuple[bytes, int]]:
    """Bytes and mtime (ns) of every file under ``folder``."""
    return {str(q.relative_to(folder)): (q.read_bytes(), q.stat().st_mtime_ns)
            for q in sorted(folder.rglob('*')) if q.is_file()}


def one_error_line(capsys: pytest.CaptureFixture[str], *words: str) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('his_fvi_analyze: '), captured.err
    assert 'Traceback' not in captured.err + captured.out
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


@pytest.fixture
def run(session: FviSession, tmp_path: Path) -> Path:
    """A sweep's run folder, as the node writes it."""
    write_results(tmp_path / 'run', session.points, FviParams(excitation='multisine'), None,
                  session)
    return tmp_path / 'run'


def test_analysis_never_overwrites_the_sweeps_results(run: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    before = snapshot(run)
    assert main([str(run), '--out', str(run)]) == 2
    one_error_line(capsys, str(run), 'already holds results')
    assert snapshot(run) == before
    # The default folder, twice: the second analysis goes beside the first.
    assert main([str(run)]) == 0
    first = snapshot(run / 'analysis')
    assert main([str(run), '--den-order', '3']) == 0
    assert snapshot(run / 'analysis') == first
    assert len(load_model(run / 'analysis_2' / 'model.yaml').tf.den) == 4
    # Named explicitly, an occupied folder is refused; a file is refused.
    assert main([str(run), '--out', str(run / 'analysis')]) == 2
    one_error_line(capsys, 'already holds results')
    assert main([str(run), '--out', str(run / 'points.csv')]) == 2
    one_error_line(capsys, 'is a file')
    assert snapshot(run / 'analysis') == first


@pytest.mark.parametrize('orders,words', [
    (('15', '16'), ('over-parameterised', '32 coefficients', '20 point(s)')),
    (('8', '9'), ('unstable', 'pole(s) with Re >= 0')),
])
def test_unstable_and_overparameterised_fits_are_refused_unless_asked(
        run: Path, orders: tuple[str, str], words: tuple[str, ...],
        capsys: pytest.CaptureFixture[str]) -> None:
    argv = [str(run), '--num-order', orders[0], '--den-order', orders[1]]
    before = snapshot(run)
    assert main(argv) == 2
    one_error_line(capsys, 'model refused', *words)
    assert snapshot(run) == before, 'a refused model writes no folder'
    assert main(argv + ['--allow-overparameterised', '--allow-unstable']) == 0
    model = load_model(run / 'analysis' / 'model.yaml')
    assert model.extra['stable'] is False
    assert 'written as asked' in (run / 'analysis' / 'report.md').read_text()


def test_unstable_fit_is_refused_by_write_results(tmp_path: Path) -> None:
    from his_control.core.fvi import FrfPoint
    from his_control.core.lti import TransferFunction
    plant = TransferFunction.from_coefficients([100.0], [1.0, -1.0, 100.0])
    points = []
    for f in np.geomspace(0.2, 5.0, 12):
        g = complex(plant.freqresp(np.array([2 * np.pi * f]))[0])
        points.append(FrfPoint(float(f), g, 1e-3 * abs(g), 0.999, 5.0, 5.0 * abs(g), 4, 800))
    res = write_results(tmp_path / 'unstable', points,
                        from_flat(FviParams, {'fit.num_order': 0}))
    assert res.model is None and 'model' not in res.files and res.fit is not None
    assert res.refused.startswith('the fit is unstable: 2 pole(s)')
    assert 'Model refused, no model.yaml written' in res.files['report'].read_text()
    assert {'points', 'params', 'bode', 'report'} <= set(res.files)
    ok = write_results(tmp_path / 'asked', points,
                       from_flat(FviParams, {'fit.num_order': 0, 'fit.allow_unstable': True}))
    assert ok.refused == '' and ok.model is not None
    assert ok.model.si().poles().real.max() == pytest.approx(0.5, rel=1e-3)


def test_points_below_the_quality_thresholds_withhold_the_model(session: FviSession,
                                                                tmp_path: Path) -> None:
    from dataclasses import replace
    points = list(session.points)
    # A line of noise, -6 dB; a transient: coherence 0.14 (issue 13). Two of 20: left out of
    # the fit, listed in the report; the model comes from the 18 good points.
    points[3] = replace(points[3], std=2.0 * abs(points[3].g))
    points[7] = replace(points[7], coherence=0.14)
    params = FviParams(excitation='multisine')
    res = write_results(tmp_path / 'two_poor', points, params, None, session)
    assert not res.refused and res.model is not None and 'model' in res.files
    assert [p.f_hz for p, _ in res.failed] == [points[3].f_hz, points[7].f_hz]
    report = res.files['report'].read_text()
    assert '2 of 20 point(s) below the quality thresholds left out of the fit' in report
    assert report.count('| SNR -6.0 dB < 3 dB |') == 1
    good = [p for i, p in enumerate(points) if i not in (3, 7)]
    alone = write_results(tmp_path / 'good_only', good, params)
    np.testing.assert_allclose(res.model.tf.den, alone.model.tf.den, rtol=1e-9)
    # Half of them or more below the thresholds (no rig, a sweep of noise): no model.
    noisy = [replace(p, std=2.0 * abs(p.g)) if i % 2 else p for i, p in enumerate(points)]
    res = write_results(tmp_path / 'poor', noisy, params, None, session)
    assert res.model is None and 'model' not in res.files
    assert res.refused.startswith('10 of 20 point(s) below the quality thresholds')
    assert f'{points[3].f_hz:.4g} Hz (SNR -6.0 dB < 3 dB)' in res.refused
    assert 'Model refused, no model.yaml written' in res.files['report'].read_text()
    # Nothing measured is lost: points, raw series, parameters, plot, report.
    assert {'points', 'params', 'raw', 'bode', 'report'} <= set(res.files)
    assert read_points_csv(res.files['points']) == noisy
    # Lower thresholds, asked for: the model is written.
    relaxed = from_flat(FviParams, {'excitation': 'multisine', 'fit.min_snr_db': -10.0,
                                    'fit.min_coherence': 0.1})
    assert write_results(tmp_path / 'relaxed', noisy, relaxed).model is not None
    # The good sweep passes the default thresholds.
    assert not write_results(tmp_path / 'good', session.points, params).refused


def test_write_results_never_writes_into_an_occupied_folder(session: FviSession,
                                                            tmp_path: Path) -> None:
    from his_control.analysis.output_dir import OutputDirError
    folder = tmp_path / 'taken'
    folder.mkdir()
    (folder / 'model.yaml').write_text('an earlier result\n')
    with pytest.raises(OutputDirError, match='already holds results'):
        write_results(folder, session.points, FviParams())
    assert [q.name for q in folder.iterdir()] == ['model.yaml']
    (tmp_path / 'empty').mkdir()
    assert write_results(tmp_path / 'empty', session.points, FviParams()).model is not None


@pytest.mark.parametrize('row,words', [
    ('0.0,1e-3,1e-4,1e-6', ('line 3', 'f_hz=0.0', 'positive')),
    ('-1.0,1e-3,1e-4,1e-6', ('line 3', 'f_hz=-1.0')),
    ('nan,1e-3,1e-4,1e-6', ('line 3', 'f_hz=nan')),
    ('2.0,1e-3,1e-4,-1e-6', ('line 3', 'std=-1e-06', 'positive')),
    ('2.0,inf,1e-4,1e-6', ('line 3', 'finite')),
    ('2.0,0.0,0.0,1e-6', ('line 3', 'exactly zero')),
])
def test_unusable_points_are_one_line_and_exit_2(tmp_path: Path, row: str,
                                                 words: tuple[str, ...],
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / 'run'
    run.mkdir()
    (run / 'points.csv').write_text('f_hz,re,im,std\n1.0,1e-3,2e-4,1e-6\n' + row + '\n'
                                    '3.0,1e-4,1e-4,1e-6\n4.0,1e-5,1e-5,1e-7\n')
    assert main([str(run)]) == 2
    one_error_line(capsys, *words)
    assert [q.name for q in run.iterdir()] == ['points.csv']


@pytest.mark.parametrize('content', [b'\x80\x04\x95random bytes' * 40, b'PK\x03\x04junk',
                                     b'\x93NUMPY\x01\x00v\x00{junk'])
def test_raw_record_that_is_not_an_archive(tmp_path: Path, content: bytes,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / 'raw.npz'
    path.write_bytes(content)
    with pytest.raises(ModelError) as err:
        load_raw(path)
    text = str(err.value)
    assert 'not a' in text and 'numpy archive' in text and '\n' not in text
    assert 'pickle' not in text
    assert main([str(tmp_path), '--from-raw']) == 2
    one_error_line(capsys, 'numpy archive')
    assert sorted(q.name for q in tmp_path.iterdir()) == ['raw.npz']


# --- issue 16: a rig nobody has identified: ranging, refinement, how far the fit is trusted ---

@pytest.fixture(scope='module')
def staged() -> tuple[FviSession, FviParams]:
    """T0 by multisine with ranging (a probe first) and one refinement pass that cannot reach
    its tolerance."""
    params = from_flat(FviParams, {
        'excitation': 'multisine', 'model_units': 'paper', 'ranging.enabled': True,
        'refine.enabled': True, 'refine.wn_tolerance_pct': 1e-4, 'refine.max_passes': 1})
    paper = load_model(config_path('models/paper_t0.yaml'))
    s = FviSession(params)
    run_on_rig(s, RigSimulator(SimRigParams(), paper.si()))
    assert s.state == 'done', s.reason
    return s, params


def test_report_says_how_far_the_fit_is_trusted(staged: tuple[FviSession, FviParams],
                                                tmp_path: Path) -> None:
    from his_control.core.fvi import PROBE, resonance
    session, params = staged
    paper = load_model(config_path('models/paper_t0.yaml'))
    res = write_results(tmp_path / 'run', session.points, params, paper, session)
    text = res.files['report'].read_text()
    probes = [p for p in session.points if p.kind == PROBE]
    fitted = [p for p in session.points if p.kind != PROBE]
    # One probe round or two (a round that did not settle as its fit asks runs again).
    assert len(probes) in (5, 10) and len(fitted) == 20 + 4
    assert f'{len(session.points)} point(s) ({len(probes)} of the probe, not fitted)' in text
    # The stages: what ranging chose, the refinement pass, and that it did not get there.
    assert 'Amplitude ranging: the probe (5 point(s)) gives the roll noise' in text
    assert 'Refinement pass 1:' in text and 'Resonance NOT known within' in text
    # The resonance with its uncertainties, and how they were obtained.
    assert res.fit is not None and res.resonance == resonance(res.fit)
    r = res.resonance
    assert r is not None and 0 < r.wn_rel < 1e-3 and 0 < r.zeta_rel < 1e-2
    assert f'| natural frequency f_n (Hz) | {r.f_hz:.6g} | {r.f_std_hz:.3g} |' in text
    assert f'| damping ratio zeta | {r.zeta:.5g} | {r.zeta_std:.3g} |' in text
    assert 'linearised fit covariance' in text
    # Every point with its coherence, SNR and uncertainty; the probe's marked not fitted.
    rows = [line for line in text.splitlines() if line.startswith('| ') and
            line.endswith(('| yes |', '| no: probe |'))]
    assert len(rows) == len(session.points)
    assert sum(row.endswith('| no: probe |') for row in rows) == len(probes)
    for p, row in zip(session.points, rows):
        assert f'| {p.coherence:.4f} |' in row and f'| {p.snr_db:.1f} |' in row
    # model.yaml: the fit of the fitted points only, the resonance with its uncertainties.
    model = load_model(res.files['model'])
    assert model.extra['fit_points'] == len(fitted)
    assert model.extra['resonance_hz'] == pytest.approx(r.f_hz, rel=1e-12)
    assert model.extra['resonance_hz_std'] == pytest.approx(r.f_std_hz, rel=1e-12)
    assert model.extra['damping_ratio_std'] == pytest.approx(r.zeta_std, rel=1e-12)
    lo, hi = model.extra['ranged_amplitude_nm']
    assert 0 < lo <= hi <= params.ranging.max_amplitude_nm
    assert 'linearised' in model.extra['uncertainty_method']
    # points.csv keeps the kinds: the offline fit leaves the probe out, from the points or
    # from the raw record, and gives the node's model.
    assert read_points_csv(res.files['points']) == session.points
    for extra in ([], ['--from-raw']):
        out = tmp_path / f'again{len(extra)}'
        assert main([str(res.folder), '--out', str(out)] + extra) == 0
        again = load_model(out / 'model.yaml')
        np.testing.assert_allclose(np.r_[again.tf.num, again.tf.den],
                                   np.r_[model.tf.num, model.tf.den], rtol=1e-9)
        assert again.extra['fit_points'] == len(fitted)


def test_a_sweep_aborted_in_its_probe_fits_nothing(staged: tuple[FviSession, FviParams],
                                                   tmp_path: Path) -> None:
    # Only the probe's points: reported, never fitted; no model.
    session, params = staged
    probes = [p for p in session.points if p.kind == 'probe']
    res = write_results(tmp_path / 'probe_only', probes, params)
    assert res.model is None and "no points but the probe's" in res.refused
    assert res.files['report'].read_text().count('| no: probe |') == len(probes)
