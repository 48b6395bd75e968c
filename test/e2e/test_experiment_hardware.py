"""The main job in hardware mode, end to end, against simulated devices and a simulated operator.

``his_experiment --rig hardware`` starts the hardware drivers (``lvdt_left``/``lvdt_right``
on the IIO ADC, ``motor_drive`` over CAN, ``pressure_sensors``, ``roll_actuator``), the
estimator and the controller on the devices ``sim_rig`` simulates (devices mode, lock step),
with the parameter file a rig would give (:func:`start_devices`). The job never reads
``sim/truth``; the operator (:class:`SimulatedOperator`) follows its requests on
``/diagnostics``: rest (reset), drop (a step of roll moment), hold and release (the frame
lifted to 4.56 deg, then let go). Then the report is rebuilt from the bags alone and must
equal the one the job wrote.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Callable

import pytest
import yaml

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('canopen')

from his_control.orchestration.sim_operator import simulated_rig  # noqa: E402
from his_control.recording.bag_reader import read_bag  # noqa: E402

RTF = 4.0
EXE = Path(sys.executable).parent / 'his_experiment'


def _same_report(a: Path, b: Path) -> None:
    """Two reports hold the same text, numbers and traces (figures are drawn from them)."""
    assert (a / 'README.md').read_text() == (b / 'README.md').read_text()
    assert json.loads((a / 'results.json').read_text()) == \
        json.loads((b / 'results.json').read_text())
    csvs = sorted(p.name for p in a.glob('*.csv'))
    assert csvs and csvs == sorted(p.name for p in b.glob('*.csv'))
    for name in csvs:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def _job(domain: int, params: Path, *args: str) -> list[str]:
    return [str(EXE), '--rig', 'hardware', '--sim-time', '--yes', '--params-file', str(params),
            '--domain', str(domain), *args]


def _env(domain: int) -> dict[str, str]:
    return {**os.environ, 'HIS_CONTROL_DOMAIN_HELD': str(domain)}


def test_main_job_on_the_hardware_rig(tmp_path: Path) -> None:
    out = tmp_path / 'run'
    with simulated_rig(tmp_path, RTF) as (domain, params, operator):
        job = subprocess.run(_job(domain, params, '--stages', 'drops', '--modes', 'step,release',
                                  '--runs', 'passive,aggressive', '--duration', '6', '--out',
                                  str(out)), env=_env(domain), capture_output=True, text=True,
                             timeout=1500)
    assert job.returncode == 0, job.stdout[-4000:] + job.stderr[-3000:]
    asked = [r for r, _ in operator.done]
    assert asked.count('rest') == 2 and asked.count('drop') == 2, operator.done
    assert asked.count('hold') == 2 and asked.count('release') == 2, operator.done
    manifest = yaml.safe_load((out / 'run.yaml').read_text())
    assert manifest['his_experiment']['rig'] == 'hardware'
    stages = manifest['stages']
    assert [s['status'] for s in stages] == ['done'] * 4
    for s in stages:
        bag = read_bag(out / s['bag'])
        assert bag.ok
        names = {t.lstrip('/') for t in bag.topics}
        # the hardware rig has no truth: the job neither read nor recorded it
        assert 'sim/truth' not in names
        assert {'roll/measured', 'roll/estimate', 'actuator/state', 'actuator/speed_cmd',
                'lvdt/left/displacement', 'his/pressure/p1', 'parameter_events'} <= names, names
        assert '/motor_drive' in bag.context.node_parameters
    results = json.loads((out / 'results.json').read_text())
    step = {r['label']: r for r in results['step']}
    release = {r['label']: r for r in results['release']}
    print(f'\nhardware mode: step peaks passive {step["passive"]["peak_roll_deg"]:.3f}, '
          f'aggressive {step["aggressive"]["peak_roll_deg"]:.3f} deg; settling passive '
          f'{step["passive"]["settling_time_s"]} s, aggressive '
          f'{step["aggressive"]["settling_time_s"]} s; release settling passive '
          f'{release["passive"]["settling_time_s"]} s, aggressive '
          f'{release["aggressive"]["settling_time_s"]} s')
    # The measured roll (LVDTs through the 16-bit ADC) against the topic path's 4.560 deg.
    assert abs(step['passive']['peak_roll_deg'] - 4.56) < 0.1
    assert step['aggressive']['peak_roll_deg'] < step['passive']['peak_roll_deg'] - 1.0
    for runs in (step, release):
        assert runs['aggressive']['settling_time_s'] is not None
        assert runs['passive']['settling_time_s'] is not None
        assert runs['aggressive']['settling_time_s'] < 0.8 * runs['passive']['settling_time_s']
        assert runs['aggressive']['max_travel_m'] > 0.0
    # The report again, from the run folder alone.
    again = subprocess.run([str(EXE), '--report-only', str(out), '--out',
                            str(tmp_path / 'again')], capture_output=True, text=True,
                           timeout=300)
    assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-2000:]
    _same_report(out, tmp_path / 'again')


def _aggressive_drop_then(domain: int, params: Path, out: Path,
                          act: Callable[[subprocess.Popen[str]], None]) -> tuple[int, str]:
    """The hardware job on one aggressive step drop; ``act(job)`` as soon as it has seen the
    drop (the controller driving the motor); the job's exit code and output."""
    job = subprocess.Popen(_job(domain, params, '--stages', 'drops', '--modes', 'step', '--runs',
                                'aggressive', '--duration', '30', '--out', str(out)),
                           env=_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True)
    lines = []
    try:
        assert job.stdout is not None
        for line in job.stdout:
            lines.append(line)
            if 'drop seen at' in line:
                act(job)
                break
        rest, _ = job.communicate(timeout=300)
    finally:
        if job.poll() is None:
            job.kill()
            job.wait()
    text = ''.join(lines) + rest
    assert any('drop seen at' in line for line in lines), text[-3000:]
    return job.returncode, text


def test_ctrl_c_mid_drop_stops_the_motor_before_the_job_exits(tmp_path: Path) -> None:
    """SIGINT (a terminal's Ctrl-C) while the aggressive controller drives the motor after a
    drop: the job makes the controller passive and waits for the motor to stand still, then
    exits 130; the stage is marked failed, its bag closed."""
    out = tmp_path / 'run'
    with simulated_rig(tmp_path, RTF) as (domain, params, _operator):
        code, text = _aggressive_drop_then(domain, params, out,
                                           lambda job: job.send_signal(signal.SIGINT))
    assert code == 130, text[-3000:]
    assert 'controller passive: speed command 0' in text and 'motor stopped' in text, text
    stage = yaml.safe_load((out / 'run.yaml').read_text())['stages'][0]
    assert stage['status'].startswith('failed'), stage
    assert read_bag(out / stage['bag']).ok


def test_a_drive_fault_mid_drop_ends_the_job_with_the_rig_made_safe(tmp_path: Path) -> None:
    """The simulated drive faults (EMCY) while the aggressive controller drives the motor:
    motor_drive stops the motor and says so; the job stops the stage, makes the controller
    passive, waits for the motor to stand still and exits 1 with the reason."""
    out = tmp_path / 'run'
    with simulated_rig(tmp_path, RTF) as (domain, params, operator):
        code, text = _aggressive_drop_then(
            domain, params, out, lambda _job: operator.set_rig({'device_faults.drive': 'fault'}))
        operator.set_rig({'device_faults.drive': 'none'})
    assert code == 1, text[-3000:]
    assert 'FAILED: motor_drive: fault' in text, text[-3000:]
    assert 'controller passive: speed command 0' in text and 'motor stopped' in text, text
    stage = yaml.safe_load((out / 'run.yaml').read_text())['stages'][0]
    assert stage['status'].startswith('failed: motor_drive: fault'), stage
    assert read_bag(out / stage['bag']).ok
