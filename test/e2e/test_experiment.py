"""The main job end to end: sim_rig as its own process, drop tests over ROS, the report."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path


def test_main_job_short_run(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / 'his_experiment'
    out = tmp_path / 'report'
    result = subprocess.run([str(exe), '--duration', '7', '--speed', '5', '--out', str(out)],
                            capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stdout + result.stderr
    table = (out / 'README.md').read_text()
    step = re.search(r'\| passive, step \| ([\d.]+) \| 4.56 \| ([\d.]+) \|', table)
    release = re.search(r'\| passive, release \| ([\d.]+) \| \(start angle\) \| ([\d.]+) \|',
                        table)
    assert step and release, table
    assert abs(float(step.group(1)) - 4.56) < 0.05
    assert abs(float(step.group(2)) - 5.0) < 0.2
    assert abs(float(release.group(1)) - 4.56) < 0.05
    assert abs(float(release.group(2)) - 5.0) < 0.2
    assert (out / 'drop_passive_step.csv').read_text().startswith('t_s,roll_deg')
    assert (out / 'logs' / 'sim_rig.log').exists()


def test_main_job_refuses_bad_arguments(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / 'his_experiment'
    result = subprocess.run([str(exe), '--duration', '-3', '--out', str(tmp_path)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and '--duration must be' in result.stderr
