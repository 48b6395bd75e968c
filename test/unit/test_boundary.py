"""The pure folders never import ROS, and the core never imports the simulator or the device
I/O: parsed with ast, so lazy imports in functions count."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2] / 'his_control'
PURE = ['core', 'recording', 'analysis', 'io', 'sim']
#: Packages beside the core that it must not depend on.
CORE_FORBIDDEN = ('his_control.sim', 'his_control.io')
FORBIDDEN_EXACT = {'rclpy', 'std_srvs', 'ament_index_python', 'rosidl_runtime_py',
                   'builtin_interfaces', 'rosgraph_msgs', 'rcl_interfaces', 'launch'}


def _forbidden(module: str) -> bool:
    top = module.split('.')[0]
    return top in FORBIDDEN_EXACT or top.endswith('_msgs') or top.endswith('_srvs') or \
        module.startswith('his_control.ros')


def _core_forbidden(module: str) -> bool:
    return any(module == p or module.startswith(p + '.') for p in CORE_FORBIDDEN)


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.Call) and getattr(node.func, 'id', '') == '__import__' \
                and node.args and isinstance(node.args[0], ast.Constant):
            found.append((node.lineno, str(node.args[0].value)))
    return found


def _pure_files() -> list[Path]:
    files = [p for d in PURE for p in sorted((ROOT / d).rglob('*.py'))]
    files.append(ROOT / 'resources.py')
    return files


@pytest.mark.parametrize('path', _pure_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_pure_module_has_no_ros_import(path: Path) -> None:
    bad = [(line, mod) for line, mod in _imports(path) if _forbidden(mod)]
    assert not bad, f'{path}: ROS imports in a pure module: {bad}'


def test_checker_catches_a_ros_import(tmp_path: Path) -> None:
    sample = tmp_path / 'bad.py'
    sample.write_text('def f():\n    from sensor_msgs.msg import JointState\n    import rclpy\n')
    assert [m for _, m in _imports(sample) if _forbidden(m)] == ['sensor_msgs.msg', 'rclpy']


@pytest.mark.parametrize('path', sorted((ROOT / 'core').rglob('*.py')),
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_core_imports_neither_sim_nor_io(path: Path) -> None:
    bad = [(line, mod) for line, mod in _imports(path) if _core_forbidden(mod)]
    assert not bad, f'{path}: the core imports the simulator or the device I/O: {bad}'


def test_checker_catches_a_sim_or_io_import(tmp_path: Path) -> None:
    sample = tmp_path / 'bad.py'
    sample.write_text('import his_control.sim.rig\n'
                      'def f():\n    from his_control.io.iio import IioReader\n'
                      '    from his_control.simulation import x\n')
    assert [m for _, m in _imports(sample) if _core_forbidden(m)] == \
        ['his_control.sim.rig', 'his_control.io.iio']
