"""The main job end to end: the node graph as separate processes, drops over ROS, the report."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def test_main_job_short_run(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / 'his_experiment'
    out = tmp_path / 'report'
    result = subprocess.run([str(exe), '--duration', '8', '--speed', '4', '--out', str(out)],
                            capture_output=True, text=True, timeout=400)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    results = json.loads((out / 'results.json').read_text())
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
    for name in ('README.md', 'drop_step.png', 'drop_release.png', 'drop_step_passive.csv'):
        assert (out / name).is_file(), name
    for node in ('sim_rig', 'lvdt_left', 'lvdt_right', 'roll_estimator', 'lqr_controller'):
        assert (out / 'logs' / f'{node}.log').is_file(), node


def test_main_job_refuses_bad_arguments(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / 'his_experiment'
    for args, message in ((['--duration', '-3'], '--duration must be'),
                          (['--modes', 'bounce'], '--modes takes')):
        result = subprocess.run([str(exe), *args, '--out', str(tmp_path)],
                                capture_output=True, text=True, timeout=60)
        assert result.returncode == 2 and message in result.stderr
