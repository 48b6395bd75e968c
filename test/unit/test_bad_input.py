"""Malformed input to the pure loaders and the offline tools: one clear line, nothing changed.

(Issue 9.) Each refusal names the file or parameter and the reason on one line, without a
traceback; a tool that refuses writes no output file and a bag is never modified by reading it.
The cases already covered elsewhere (test_params, test_model_io, test_lqr, test_bag_roundtrip,
test_drop_report, test_fvi_report) are not repeated here.
"""
from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import pytest
from bag_damage import corrupt_chunk

from his_control.core.errors import ConfigError, HisControlError, ModelError
from his_control.core.estimation import RollEstimator, RollEstimatorParams
from his_control.core.fvi import FviParams, check_plan
from his_control.core.lqr import LqrDesignParams, design_lqr
from his_control.core.lti import TransferFunction
from his_control.core.lvdt.params import LvdtDriverParams
from his_control.core.model_io import load_model
from his_control.core.params import from_flat, load_node_yaml
from his_control.recording.bag_reader import BagReadError, read_bag, recover_bag
from his_control.recording.bag_writer import BagWriteError, BagWriter
from his_control.recording.params import PlayerParams, RecorderParams
from his_control.sim.rig import SimRigParams
from his_control.ros.fvi_sweep import FviSweepParams

ROOT = Path(__file__).resolve().parents[2]
STEP = ROOT / 'bags' / 'reference' / 'passive_step'

MODEL = 'num: {num}\nden: {den}\ninput_unit: N*m\noutput_unit: rad\n'
UNSTABLE = TransferFunction.from_coefficients([1.0], [1.0, -1.0, 100.0])
UNDAMPED = TransferFunction.from_coefficients([1.0], [1.0, 0.0, 100.0])
INTEGRATOR = TransferFunction.from_coefficients([1.0], [1.0, 0.0])


def one_line(exc: BaseException, *words: str) -> str:
    text = str(exc)
    assert '\n' not in text, text
    for word in words:
        assert word in text, (word, text)
    return text


def snapshot(folder: Path) -> dict[str, tuple[bytes, int]]:
    """Bytes and mtime (ns) of every file under ``folder``."""
    return {str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob('*')) if p.is_file()}


# --- parameter files -------------------------------------------------------------------------
@pytest.mark.parametrize('text,words', [
    ('sim_rig:\n  ros__parameters:\n    publish_rate_hz: [\n', ('cannot read', 'line 4')),
    ('sim_rig:\n  ros__parameters:\n   bad: 1\n  oops\n', ('cannot read', 'line')),
    ('- sim_rig\n- lqr_controller\n', ('expected a mapping', 'list')),
    ('just a string\n', ('expected a mapping', 'str')),
    ('', ('expected a mapping',)),
    ('sim_rig: [1, 2]\n', ('sim_rig has no ros__parameters',)),
    ('lqr_controller:\n  ros__parameters:\n    mode: active\n',
     ('no section for node sim_rig', 'lqr_controller')),
])
def test_parameter_file_structure_errors_are_one_line(tmp_path: Path, text: str,
                                                      words: tuple[str, ...]) -> None:
    path = tmp_path / 'params.yaml'
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_node_yaml(path, 'sim_rig')
    one_line(err.value, str(path), *words)


def test_missing_parameter_file_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as err:
        load_node_yaml(tmp_path / 'nope.yaml', 'sim_rig')
    one_line(err.value, 'nope.yaml', 'No such file')


@pytest.mark.parametrize('cls,values,words', [
    # unknown names, every node's parameter class (SimRigParams: test_params)
    (RollEstimatorParams, {'measurment_noise_rad': 1e-4}, ('unknown parameter',
                                                           'measurment_noise_rad')),
    (LvdtDriverParams, {'calibration.gain': 0.01}, ('unknown parameter', 'calibration.gain')),
    (FviParams, {'fit.order': 3}, ('unknown parameter', 'fit.order')),
    (RecorderParams, {'topic': 'a'}, ('unknown parameter', 'topic')),
    (PlayerParams, {'speed': 2.0}, ('unknown parameter', 'speed')),
    # wrong types
    (RollEstimatorParams, {'gate_sigma': 'wide'}, ('gate_sigma', 'expected a number')),
    (LvdtDriverParams, {'recovery_samples': 2.5}, ('recovery_samples', 'integer')),
    (FviSweepParams, {'autostart': 'yes'}, ('autostart', 'true or false')),
    (LvdtDriverParams, {'calibration.polynomial_v_to_m': [0.0, 'x']},
     ('calibration.polynomial_v_to_m', 'list of numbers')),
    (RecorderParams, {'topics': ['a', 'b']}, ('topics', 'expected a string')),
    # zero or negative rates and noise values
    (SimRigParams, {'physics_rate_hz': 0.0}, ('physics_rate_hz', 'at least')),
    (SimRigParams, {'lvdt.noise_std_v': -0.01}, ('lvdt.noise_std_v', 'at least 0')),
    (RollEstimatorParams, {'measurement_noise_rad': 0.0}, ('measurement_noise_rad',
                                                           'greater than 0')),
    (RollEstimatorParams, {'process_noise_nm_sqrt_s': -1.0}, ('process_noise_nm_sqrt_s',)),
    (RollEstimatorParams, {'predict_rate_hz': 0.0}, ('predict_rate_hz',)),
    (LvdtDriverParams, {'sample_rate_hz': -200.0}, ('sample_rate_hz',)),
    (FviParams, {'sample_rate_hz': 0.0}, ('sample_rate_hz',)),
    (FviParams, {'amplitude_nm': 0.0}, ('amplitude_nm', 'greater than 0')),
    (PlayerParams, {'rate': 0.0}, ('rate',)),
    (PlayerParams, {'clock_rate_hz': -1.0}, ('clock_rate_hz',)),
    (RecorderParams, {'chunk_interval_s': 0.0}, ('chunk_interval_s',)),
    # unknown presets and choices
    (LqrDesignParams, {'preset': 'reckless'}, ('preset', 'moderate, aggressive, custom')),
    (LqrDesignParams, {'design_units': 'imperial'}, ('design_units', 'one of')),
    (SimRigParams, {'plant': 'rocket'}, ('plant', 'transfer_function, half_car')),
    (FviParams, {'excitation': 'chirp'}, ('excitation', 'stepped, multisine')),
    (RecorderParams, {'compression': 'brotli'}, ('compression', 'zstd')),
    # wrong model orders for the fit
    (FviParams, {'fit.num_order': 3}, ('fit.num_order', 'improper')),
    (FviParams, {'fit.den_order': 0}, ('fit.den_order', 'at least 1')),
])
def test_bad_values_name_the_parameter(cls: type[Any], values: dict[str, Any],
                                       words: tuple[str, ...]) -> None:
    with pytest.raises(ConfigError) as err:
        from_flat(cls, values)
    one_line(err.value, *words)


def test_multisine_that_cannot_fit_is_refused_at_once() -> None:
    with pytest.raises(ConfigError) as err:
        check_plan(FviParams(excitation='multisine', count=40, f_min_hz=1.0))
    one_line(err.value, '40 lines', 'count')


# --- model files -----------------------------------------------------------------------------
@pytest.mark.parametrize('num,den,words', [
    ('[1.0]', '[5.0]', ('order 1 or more',)),
    ('[1.0]', '[0.0, 0.0]', ('den is all zeros',)),
    ('[0.0]', '[1.0, 2.0]', ('num is all zeros',)),
    ('[]', '[1.0, 2.0]', ('non-empty',)),
    ('[1.0]', '[1.0, .nan]', ('finite',)),
    ('[1.0]', '[1.0, true]', ('den must be a list of numbers',)),
    ('[1.0, 2.0, 3.0, 4.0]', '[1.0, 2.0, 3.0]', ('improper', 'num order 3')),
])
def test_model_files_of_wrong_order_or_values(tmp_path: Path, num: str, den: str,
                                              words: tuple[str, ...]) -> None:
    path = tmp_path / 'm.yaml'
    path.write_text(MODEL.format(num=num, den=den))
    with pytest.raises(ModelError) as err:
        load_model(path)
    one_line(err.value, str(path), *words)


def test_model_yaml_syntax_error_is_one_line_with_the_place(tmp_path: Path) -> None:
    path = tmp_path / 'm.yaml'
    path.write_text('num: [1.0\nden: [1.0, 2.0]\n')
    with pytest.raises(ModelError) as err:
        load_model(path)
    one_line(err.value, str(path), 'not valid YAML', 'line ')


@pytest.mark.parametrize('plant', [UNSTABLE, UNDAMPED, INTEGRATOR],
                         ids=['unstable', 'undamped', 'integrator'])
def test_design_and_estimator_refuse_a_plant_that_is_not_stable(plant: TransferFunction) -> None:
    with pytest.raises(ModelError) as err:
        design_lqr(plant, LqrDesignParams())
    one_line(err.value, 'LQR design', 'not stable', 'poles')
    with pytest.raises(ModelError) as err:
        RollEstimator(RollEstimatorParams(), plant)
    one_line(err.value, 'roll estimator', 'not stable')


def test_design_refuses_a_non_proper_plant() -> None:
    with pytest.raises(ModelError, match='strictly proper'):
        design_lqr(TransferFunction.from_coefficients([1.0, 0.0], [1.0, 2.0]),
                   LqrDesignParams())


# --- his_lqr_design --------------------------------------------------------------------------
def _write_model(tmp_path: Path, num: str, den: str) -> Path:
    path = tmp_path / 'model.yaml'
    path.write_text(MODEL.format(num=num, den=den))
    return path


@pytest.mark.parametrize('case', ['unstable', 'improper', 'syntax', 'preset', 'r',
                                  'unknown', 'wrong_node'])
def test_lqr_design_tool_refuses_and_writes_nothing(tmp_path: Path, case: str,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from his_control.analysis.lqr_design import main
    args = []
    expect = {'unstable': 'not stable', 'improper': 'improper', 'syntax': 'cannot read',
              'preset': 'preset', 'r': 'r=0.0', 'unknown': 'gain',
              'wrong_node': 'no section for node lqr_controller'}[case]
    if case == 'unstable':
        args = ['--model', str(_write_model(tmp_path, '[100.0]', '[1.0, -1.0, 100.0]'))]
    elif case == 'improper':
        args = ['--model', str(_write_model(tmp_path, '[1.0, 2.0, 3.0]', '[1.0, 1.0]'))]
    else:
        cfg = tmp_path / 'ctrl.yaml'
        body = {'syntax': 'design: [\n', 'preset': 'design:\n        preset: wild\n',
                'r': 'design:\n        r: 0.0\n',
                'unknown': 'design:\n        gain: 2.0\n', 'wrong_node': 'mode: active\n'}
        node = 'roll_estimator' if case == 'wrong_node' else 'lqr_controller'
        cfg.write_text(f'{node}:\n  ros__parameters:\n    ' + body[case])
        args = ['--controller-config', str(cfg)]
    out = tmp_path / 'design'
    assert main(args + ['--out', str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('his_lqr_design: '), captured.err
    assert expect in lines[0], lines[0]
    assert 'Traceback' not in captured.err + captured.out
    assert not out.exists()


@pytest.mark.parametrize('case', ['huge_coefficients', 'tiny_damping_huge', 'sample_rate_0',
                                  'sample_rate_nan', 'out_is_a_file', 'out_holds_results'])
def test_lqr_design_unusable_input_exits_2_without_a_traceback(
        tmp_path: Path, case: str, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 13: numerical failures, bad rates and occupied outputs are one line, exit 2."""
    from his_control.analysis.lqr_design import main
    out = tmp_path / 'design'
    args = ['--out', str(out)]
    if case == 'huge_coefficients':
        args += ['--model', str(_write_model(tmp_path, '[1.0e+300]', '[1.0, 1.0, 1.0e+300]'))]
    elif case == 'tiny_damping_huge':
        args += ['--model', str(_write_model(tmp_path, '[1.0]', '[1.0, 1.0e+200, 1.0]'))]
    elif case.startswith('sample_rate'):
        args += ['--sample-rate', '0' if case.endswith('0') else 'nan']
    elif case == 'out_is_a_file':
        out.write_text('keep\n')
    else:
        out.mkdir()
        (out / 'lqr_bode.png').write_bytes(b'an earlier figure')
    before = snapshot(tmp_path)
    if case.startswith('sample_rate'):
        with pytest.raises(SystemExit) as exit_:
            main(args)
        assert exit_.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert '--sample-rate' in err[-1]
    else:
        assert main(args) == 2
        captured = capsys.readouterr()
        err = captured.err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith('his_lqr_design: '), captured.err
        words = {'huge_coefficients': 'failed numerically', 'tiny_damping_huge': 'failed',
                 'out_is_a_file': 'is a file', 'out_holds_results': 'already holds results'}
        assert words[case] in err[0], err[0]
        assert captured.out == ''
    assert snapshot(tmp_path) == before
    if case in ('huge_coefficients', 'tiny_damping_huge', 'sample_rate_0', 'sample_rate_nan'):
        assert not out.exists()


def test_lqr_design_default_folder_is_never_overwritten(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    from his_control.analysis.lqr_design import main
    monkeypatch.chdir(tmp_path)
    assert main([]) == 0
    first = snapshot(tmp_path / 'report' / 'design')
    assert sorted(first) == ['lqr_bode.png', 'lqr_poles.png']
    assert main([]) == 0
    assert snapshot(tmp_path / 'report' / 'design') == first
    second = sorted(snapshot(tmp_path / 'report' / 'design_2'))
    assert second == ['lqr_bode.png', 'lqr_poles.png']


# --- his_fvi_analyze -------------------------------------------------------------------------
def _points(folder: Path) -> Path:
    """A small valid points.csv of T0 (SI), in ``folder``."""
    import numpy as np
    tf = TransferFunction.from_coefficients([-1.7e-3, 0.19], [1.0, 1.547, 176.7])
    folder.mkdir(parents=True, exist_ok=True)
    lines = ['f_hz,re,im,std']
    for f in np.geomspace(0.1, 10.0, 12):
        g = tf.freqresp(np.array([2 * np.pi * f]))[0]
        lines.append(f'{float(f)!r},{float(g.real)!r},{float(g.imag)!r},{float(abs(g)) * 1e-3!r}')
    (folder / 'points.csv').write_text('\n'.join(lines) + '\n')
    return folder


@pytest.mark.parametrize('args,words', [
    (['--num-order', '3'], ('fit.num_order=3', 'improper')),
    (['--den-order', '0'], ('fit.den_order=0',)),
    (['--num-order', '-1'], ('fit.num_order=-1',)),
    (['--params', 'PARAMS'], ('cannot read parameter file',)),
    (['--reference', 'MISSING'], ('cannot read model file',)),
])
def test_fvi_analyze_refuses_and_keeps_the_old_results(tmp_path: Path, args: list[str],
                                                       words: tuple[str, ...],
                                                       capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    from his_control.analysis.fvi_report import main
    run = _points(tmp_path / 'run')
    (tmp_path / 'bad_params.yaml').write_text('fvi_sweep:\n  ros__parameters:\n    count: [\n')
    args = [str(tmp_path / 'bad_params.yaml') if a == 'PARAMS' else
            str(tmp_path / 'missing.yaml') if a == 'MISSING' else a for a in args]
    old = run / 'analysis'
    old.mkdir()
    (old / 'model.yaml').write_text('previous result\n')
    before = snapshot(run)
    assert main([str(run)] + args) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('his_fvi_analyze: '), captured.err
    one_line(Exception(lines[0]), *words)
    assert 'Traceback' not in captured.err + captured.out
    assert snapshot(run) == before, 'a refused analysis must not touch the run folder'


# --- his_experiment (argument errors only) ---------------------------------------------------
@pytest.mark.parametrize('args,word', [
    (['--duration', '-1'], '--duration'),
    (['--duration', 'nan'], '--duration'),
    (['--speed', '0'], '--speed'),
    (['--modes', 'bounce'], '--modes'),
    (['--fvi-lines', '0'], '--fvi-lines'),
    (['--fvi-fmin', '-0.1'], '--fvi-fmin'),
    (['--duration', 'long'], '--duration'),
    (['--stages', 'dance'], '--stages'),
    (['--runs', 'wild'], '--runs'),
    (['--attach'], '--attach'),
    (['--rig', 'hardware', '--real-time'], '--real-time'),
    (['--rig', 'hardware', '--params-file', '/nonexistent.yaml'], '--params-file'),
    (['--drop-threshold-deg', '0'], '--drop-threshold-deg'),
])
def test_experiment_argument_errors(tmp_path: Path, args: list[str], word: str,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    from his_control.orchestration.experiment import main
    out = tmp_path / 'report'
    with pytest.raises(SystemExit) as exit_:
        main(args + ['--out', str(out)])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert 'Traceback' not in err and word in err.strip().splitlines()[-1], err
    assert not out.exists()


def test_experiment_report_only_refuses_a_folder_that_is_not_a_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from his_control.orchestration.experiment import main
    (tmp_path / 'run').mkdir()
    (tmp_path / 'run' / 'notes.txt').write_text('not a run\n')
    with pytest.raises(SystemExit) as exit_:
        main(['--report-only', str(tmp_path / 'run')])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert 'not a his_experiment run folder' in err and 'Traceback' not in err
    assert sorted(p.name for p in (tmp_path / 'run').iterdir()) == ['notes.txt']


# --- bags ------------------------------------------------------------------------------------
def _damaged(tmp_path: Path, how: str) -> Path:
    bag = tmp_path / how
    shutil.copytree(STEP, bag)
    f = next(bag.glob('*.mcap'))
    raw = bytearray(f.read_bytes())
    if how == 'truncated':
        f.write_bytes(bytes(raw[:len(raw) // 3]))
    elif how == 'corrupted':
        corrupt_chunk(f, after_s=4.0)
    elif how == 'bad_metadata':
        (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: [\n')
    return bag


@pytest.mark.parametrize('how', ['truncated', 'corrupted', 'bad_metadata'])
def test_reading_a_damaged_bag_never_modifies_it(tmp_path: Path, how: str) -> None:
    bag = _damaged(tmp_path, how)
    before = snapshot(bag)
    data = read_bag(bag)
    assert data.damage and all('\n' not in str(d) for d in data.damage)
    assert data.messages, 'what could be read is returned'
    recover_bag(bag, tmp_path / 'recovered')
    assert snapshot(bag) == before


def test_recover_refuses_an_existing_bag_and_a_missing_source(tmp_path: Path) -> None:
    target = tmp_path / 'target'
    shutil.copytree(STEP, target)
    before = snapshot(target)
    with pytest.raises(BagWriteError) as err:
        recover_bag(_damaged(tmp_path, 'truncated'), target)
    one_line(err.value, 'already holds a bag')
    assert snapshot(target) == before
    with pytest.raises(BagReadError) as err2:
        recover_bag(tmp_path / 'nowhere', tmp_path / 'new')
    one_line(err2.value, 'no such bag')
    assert not (tmp_path / 'new').exists()


def _unknown_types_bag(path: Path) -> Path:
    """sim/truth of a type installed nowhere without a schema, roll/measured whose schema
    does not parse: nothing in it can be decoded."""
    t0 = 1_700_000_000 * 10**9
    with BagWriter(path) as w:
        for i in range(50):
            w.write_message('/sim/truth', 'nowhere_msgs/msg/Truth', '', b'\x00\x01\x00\x00',
                            t0 + i * 5_000_000)
            w.write_message('/roll/measured', 'geometry_msgs/msg/Vector3Stamped',
                            'garbage schema ###', b'\x00\x01\x00\x00', t0 + i * 5_000_000)
    return path


def test_read_bag_with_unparsable_schema_fails_once_per_topic(
        tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    data = read_bag(_unknown_types_bag(tmp_path / 'unknown'))
    assert data.ok and len(data.messages) == 100
    reasons = set()
    for m in data.on('/roll/measured'):
        with pytest.raises(HisControlError) as err:
            data.decode(m)
        reasons.add(one_line(err.value, 'schema does not parse'))
    assert len(reasons) == 1
    captured = capfd.readouterr()
    assert 'Error processing' not in captured.err, 'the third-party parser must stay quiet'


def test_drop_report_on_a_bag_of_unknown_types(tmp_path: Path,
                                               capfd: pytest.CaptureFixture[str]) -> None:
    from his_control.analysis.drop_report import main
    bag = _unknown_types_bag(tmp_path / 'unknown')
    before = snapshot(bag)
    out = tmp_path / 'out'
    assert main([str(bag), '--out', str(out)]) == 2      # unusable input (was 1, issue 13)
    captured = capfd.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    one_line(Exception(lines[0]), 'his_drop_report: ', 'nowhere_msgs/msg/Truth',
             'no ros2msg schema', 'schema does not parse')
    assert 'Traceback' not in captured.err
    assert not out.exists()
    assert snapshot(bag) == before


@pytest.mark.parametrize('how', ['truncated', 'corrupted'])
def test_drop_report_leaves_a_damaged_bag_as_it_was(tmp_path: Path, how: str,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from his_control.analysis.drop_report import main
    bag = _damaged(tmp_path, how)
    before = snapshot(bag)
    main([str(bag), '--out', str(tmp_path / 'out')])
    err = capsys.readouterr().err
    assert 'Traceback' not in err
    assert [line for line in err.splitlines() if how[:7] in line or 'corrupted' in line]
    assert snapshot(bag) == before


@pytest.mark.parametrize('window', ['-1', '0', 'nan', 'soon'])
def test_drop_report_bad_window(tmp_path: Path, window: str,
                                capsys: pytest.CaptureFixture[str]) -> None:
    from his_control.analysis.drop_report import main
    with pytest.raises(SystemExit) as exit_:
        main([str(STEP), '--window', window, '--out', str(tmp_path / 'out')])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert '--window' in err.strip().splitlines()[-1] and 'Traceback' not in err
    assert not (tmp_path / 'out').exists()
