"""A Jazzy-workspace build: colcon puts an executable for every node where `ros2 run` looks."""
from __future__ import annotations

import os
import subprocess
from importlib import metadata
from pathlib import Path


def _console_scripts() -> list[str]:
    dist = metadata.distribution('his_control')
    return sorted(ep.name for ep in dist.entry_points if ep.group == 'console_scripts')


def test_every_node_has_an_executable_under_lib(workspace: Path) -> None:
    lib = workspace / 'install' / 'his_control' / 'lib' / 'his_control'
    scripts = _console_scripts()
    assert 'sim_rig' in scripts
    for name in scripts:
        exe = lib / name
        assert exe.is_file(), f'{exe} missing: ros2 run his_control {name} would fail'
        assert os.access(exe, os.X_OK), f'{exe} is not executable'


def test_package_is_indexed_and_config_installed(workspace: Path) -> None:
    prefix = workspace / 'install' / 'his_control'
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' /
            'his_control').is_file()
    assert (prefix / 'share' / 'his_control' / 'package.xml').is_file()
    assert (prefix / 'share' / 'his_control' / 'config' / 'sim_rig.yaml').is_file()
    assert (prefix / 'share' / 'his_control' / 'config' / 'models' / 'paper_t0.yaml').is_file()


def test_installed_executable_runs_and_refuses_a_bad_parameter(workspace: Path) -> None:
    prefix = workspace / 'install' / 'his_control'
    site = next(prefix.glob('lib/python3*/site-packages'))
    env = dict(os.environ, PYTHONPATH=f'{site}{os.pathsep}{os.environ.get("PYTHONPATH", "")}',
               AMENT_PREFIX_PATH=f'{prefix}{os.pathsep}{os.environ.get("AMENT_PREFIX_PATH", "")}',
               ROS_DOMAIN_ID='99')
    result = subprocess.run([str(prefix / 'lib' / 'his_control' / 'sim_rig'), '--ros-args',
                             '-p', 'drop.mode:=bounce'], env=env, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2, result.stdout + result.stderr
    assert 'drop.mode' in result.stdout and 'one of step, release' in result.stdout
