"""The pure folders never import ROS: parsed with ast, so lazy imports in functions count."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2] / 'his_control'
PURE = ['core', 'recording', 'analysis']
FORBIDDEN_EXACT = {'rclpy', 'std_srvs', 'ament_index_python', 'rosidl_runtime_py',
                   'builtin_interfaces', 'rosgraph_msgs', 'rcl_interfaces', 'launch'}


def _forbidden(module: str) -> bool:
    top = module.split('.')[0]
    return top in FORBIDDEN_EXACT or top.endswith('_msgs') or top.endswith('_srvs') or \
        module.startswith('his_control.ros')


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
