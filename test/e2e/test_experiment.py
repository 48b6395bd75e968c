"""The main job end to end: the node graph as separate processes, drops over ROS, the report."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import yaml

from his_control.recording.bag_reader import read_bag


def test_main_job_short_run(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / 'his_experiment'
    out = tmp_path / 'report'
    # The short version: fewer multisine lines from 0.5 Hz, shorter settling.
    result = subprocess.run([str(exe), '--duration', '8', '--speed', '4', '--fvi-fmin', '0.5',
                             '--fvi-lines', '10', '--fvi-settle', '3', '--out', str(out)],
                            capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    results = json.loads((out / 'results.json').read_text())
    # The identified open loop against T0 = (-97.64 s + 10630)/(s^2 + 1.547 s + 176.7): a0
    # and b0 (the resonance and the static gain) tight, b1 and a1 looser in the short sweep.
    num, den = results['identified']['num'], results['identified']['den']
    assert abs(den[2] / 176.7 - 1) < 0.01 and abs(num[-1] / 10630.0 - 1) < 0.02
    assert abs(den[1] / 1.547 - 1) < 0.1 and abs(num[0] / -97.64 - 1) < 0.15
    assert abs(results['identified']['resonance_hz'] / 2.1156 - 1) < 0.01
    assert abs(abs(results['gains_moderate'][-1]) - 316.23) < 0.01
    # the closed loops peak lower than the open loop, aggressive lowest; measured ~ predicted
    open_db = 20 * math.log10(10 ** (54.35 / 20))
    cl_m, cl_a = results['closed_loop_moderate'], results['closed_loop_aggressive']
    assert cl_a['peak_db'] < cl_m['peak_db'] < open_db
    for cl in (cl_m, cl_a):
        assert abs(cl['peak_db'] - cl['predicted_peak_db']) < 1.5
    for mode in ('step', 'release'):
        runs = {r['label']: r for r in results[mode]}
        passive, moderate, aggressive = runs['passive'], runs['moderate'], runs['aggressive']
        assert abs(passive['peak_roll_deg'] - 4.56) < 0.05
        assert abs(passive['settling_time_s'] - 5.0) < 0.2
        assert passive['max_travel_m'] == 0.0
        for active in (moderate, aggressive):
            assert active['settling_time_s'] is not None
            assert active['settling_time_s'] < 0.8 * passive['settling_time_s']
            assert active['max_travel_m'] > 0.0
            assert active['estimate_rms_error_rad'] < 2e-3
        if mode == 'step':
            assert aggressive['peak_roll_deg'] < moderate['peak_roll_deg'] < \
                passive['peak_roll_deg']
    for name in ('README.md', 'drop_step.png', 'drop_release.png', 'drop_step_passive.csv',
                 'fvi_open_loop.png', 'closed_loop_bode.png', 'lqr_bode.png', 'lqr_poles.png',
                 'step_responses.png'):
        assert (out / name).is_file(), name
    for node in ('sim_rig', 'lvdt_left', 'lvdt_right', 'roll_estimator', 'lqr_controller',
                 'fvi_sweep'):
        assert (out / 'logs' / f'{node}.log').is_file(), node
    # Every stage recorded into its own bag, with the run's context; the manifest says so.
    manifest = yaml.safe_load((out / 'run.yaml').read_text())
    assert manifest['his_experiment']['rig'] == 'sim'
    stages = manifest['stages']
    assert [(s['kind'], s['mode'], s['label']) for s in stages] == \
        [('fvi', '', 'open-loop')] + [('drop', m, r) for m in ('step', 'release')
                                      for r in ('passive', 'moderate', 'aggressive')] + \
        [('fvi', '', 'moderate closed-loop'), ('fvi', '', 'aggressive closed-loop')]
    for s in stages:
        assert s['status'] == 'done'
        bag = read_bag(out / s['bag'])
        assert bag.ok, s['bag']
        assert {'/lqr_controller', '/roll_estimator', '/sim_rig'} <= \
            set(bag.context.node_parameters)
        if s['kind'] == 'fvi':
            assert '/fvi_sweep' in bag.context.node_parameters
            # the sweep from its bag: the node's own points and model, to the last bit
            node = yaml.safe_load((out / s['model']).read_text())
            again = yaml.safe_load((out / 'fvi_from_bags' / s['name'] / 'model.yaml')
                                   .read_text())
            assert (again['num'], again['den']) == (node['num'], node['den'])
    # The report again from the run folder's bags alone: the same.
    again = subprocess.run([str(exe), '--report-only', str(out), '--out',
                            str(tmp_path / 'again')], capture_output=True, text=True,
                           timeout=300)
    assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-2000:]
    assert (out / 'README.md').read_text() == (tmp_path / 'again' / 'README.md').read_text()
    assert (out / 'results.json').read_text() == \
        (tmp_path / 'again' / 'results.json').read_text()
    for csv in out.glob('*.csv'):
        assert csv.read_bytes() == (tmp_path / 'again' / csv.name).read_bytes(), csv.name
    # One stage again, into the same run folder: a new bag, the old one kept, the report
    # (in report/ inside the run) made of the newest of each stage, the first one untouched.
    first = (out / 'README.md').read_text()
    more = subprocess.run([str(exe), '--run', str(out), '--stages', 'drops', '--modes', 'step',
                           '--runs', 'passive', '--duration', '8', '--speed', '4'],
                          capture_output=True, text=True, timeout=600)
    assert more.returncode == 0, more.stdout[-3000:] + more.stderr[-3000:]
    stages = yaml.safe_load((out / 'run.yaml').read_text())['stages']
    assert [s['name'] for s in stages][-2:] == ['fvi_aggressive_closed_loop',
                                                'drop_step_passive_2']
    assert all(s['status'] == 'done' for s in stages)
    assert 'the estimator restarts on it' in more.stdout     # the run's identified model
    assert (out / 'README.md').read_text() == first
    # The passive drop on the simulated rig may repeat to the last bit: which bag each
    # figure came from is in the report's list of recordings.
    newest = [s for s in stages if s['name'] == 'drop_step_passive_2'][0]['bag']
    assert f'- drop_step_passive_2: `{newest}`' in (out / 'report' / 'README.md').read_text()
    assert 'drop_step_passive_2' not in first
    assert f'- drop_step_passive: `{stages[1]["bag"]}`' in first
    assert (out / 'report' / 'drop_step_moderate.csv').read_bytes() == \
        (out / 'drop_step_moderate.csv').read_bytes()


def test_main_job_refuses_bad_arguments(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / 'his_experiment'
    for args, message in ((['--duration', '-3'], '--duration must be'),
                          (['--modes', 'bounce'], '--modes takes'),
                          (['--fvi-lines', '1'], '--fvi-lines 2..200')):
        result = subprocess.run([str(exe), *args, '--out', str(tmp_path)],
                                capture_output=True, text=True, timeout=60)
        assert result.returncode == 2 and message in result.stderr
    assert list(tmp_path.iterdir()) == []          # a refused command line writes nothing


def test_main_job_never_overwrites_a_report(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / 'his_experiment'
    (tmp_path / 'report').mkdir()
    (tmp_path / 'report' / 'README.md').write_text('an earlier run\n')
    (tmp_path / 'file').write_text('not a folder\n')
    for out, message in ((tmp_path / 'report', 'already holds results'),
                         (tmp_path / 'file' / 'sub', 'is a file, not a folder')):
        result = subprocess.run([str(exe), '--out', str(out)], capture_output=True,
                                text=True, timeout=60)
        assert result.returncode == 2 and message in result.stderr, result.stderr
        assert 'Traceback' not in result.stderr
    assert (tmp_path / 'report' / 'README.md').read_text() == 'an earlier run\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['file', 'report']
