"""package.xml against the package's real imports, so that rosdep can install what it needs.

The imports are read with ast from the sources (lazy imports in functions count):
his_control/ and launch/ at run time, test/, bench/ and tools/ at test time, setup.py at build
time. Every third-party module imported must be declared (a rosdep key, or a pip-only name in
package.xml's comments, pinned in requirements.txt), and nothing may be declared that is not
imported or run. Every key must be one verified against rosdistro (KEYS: the test cannot
download rosdistro, so the table says where each key was found). The checker itself is tested
on synthetic packages in tmp_path, so it provably fails on a mismatch.
"""
from __future__ import annotations

import ast
import hashlib
import re
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = 'his_control'

#: Where the code of each phase lives (globs under the package root).
RUN_GLOBS = ('his_control/**/*.py', 'launch/*.py')
TEST_GLOBS = ('test/**/*.py', 'bench/*.py', 'tools/*.py')
BUILD_GLOBS = ('setup.py',)

_PYTHON = 'ros/rosdistro rosdep/python.yaml'
_JAZZY = 'ROS 2 Jazzy package'
#: Every key package.xml may use, with where it was found. rosdep keys: read in ros/rosdistro
#: rosdep/python.yaml (a stored copy; the rule it has for Ubuntu and Debian is noted).
#: ROS packages: released into Jazzy (their Jazzy sources or wheels, version noted).
KEYS: dict[str, str] = {
    'python3-can': f'{_PYTHON}: debian/ubuntu python3-can',
    'python3-catkin-pkg-modules': f'{_PYTHON}: debian/ubuntu python3-catkin-pkg-modules',
    'python3-colcon-common-extensions': f'{_PYTHON}: debian/ubuntu '
                                        'python3-colcon-common-extensions',
    'python3-flake8': f'{_PYTHON}: ubuntu python3-flake8; debian up to bullseye only',
    'python3-matplotlib': f'{_PYTHON}: debian/ubuntu python3-matplotlib',
    'python3-mypy': f'{_PYTHON}: ubuntu python3-mypy; debian up to bullseye only',
    'python3-numpy': f'{_PYTHON}: debian/ubuntu python3-numpy',
    'python3-pytest': f'{_PYTHON}: debian/ubuntu python3-pytest',
    'python3-scipy': f'{_PYTHON}: debian/ubuntu python3-scipy',
    'python3-serial': f'{_PYTHON}: debian/ubuntu python3-serial',
    'python3-setuptools': f'{_PYTHON}: debian/ubuntu python3-setuptools',
    'python3-yaml': f'{_PYTHON}: debian/ubuntu python3-yaml',
    'rclpy': f'{_JAZZY} (ros2/rclpy 7.1)',
    'builtin_interfaces': f'{_JAZZY} (ros2/rcl_interfaces 2.0)',
    'lifecycle_msgs': f'{_JAZZY} (ros2/rcl_interfaces 2.0)',
    'rcl_interfaces': f'{_JAZZY} (ros2/rcl_interfaces 2.0)',
    'rosgraph_msgs': f'{_JAZZY} (ros2/rcl_interfaces 2.0)',
    'diagnostic_msgs': f'{_JAZZY} (ros2/common_interfaces 5.3)',
    'geometry_msgs': f'{_JAZZY} (ros2/common_interfaces 5.3)',
    'sensor_msgs': f'{_JAZZY} (ros2/common_interfaces 5.3)',
    'std_msgs': f'{_JAZZY} (ros2/common_interfaces 5.3)',
    'std_srvs': f'{_JAZZY} (ros2/common_interfaces 5.3)',
    'launch': f'{_JAZZY} (ros2/launch 3.4)',
    'launch_ros': f'{_JAZZY} (ros2/launch_ros 0.26)',
    'ros2launch': f'{_JAZZY} (ros2/launch_ros 0.26)',
    'ros2cli': f'{_JAZZY} (ros2/ros2cli 0.32)',
    'ros2lifecycle': f'{_JAZZY} (ros2/ros2cli 0.32)',
    'ros2param': f'{_JAZZY} (ros2/ros2cli 0.32)',
    'ros2pkg': f'{_JAZZY} (ros2/ros2cli 0.32)',
    'ros2run': f'{_JAZZY} (ros2/ros2cli 0.32)',
    'ros2service': f'{_JAZZY} (ros2/ros2cli 0.32)',
    'ros2topic': f'{_JAZZY} (ros2/ros2cli 0.32)',
}

#: ROS packages imported as Python modules: the module's name is the package's (the key).
ROS_MODULES = frozenset({
    'rclpy', 'builtin_interfaces', 'lifecycle_msgs', 'rcl_interfaces', 'rosgraph_msgs',
    'diagnostic_msgs', 'geometry_msgs', 'sensor_msgs', 'std_msgs', 'std_srvs', 'launch',
    'launch_ros',
})


@dataclass(frozen=True)
class Dist:
    """A third-party module's distribution: its rosdep key (None: pip only) and PyPI name."""

    key: str | None
    pypi: str


#: Third-party (non-ROS) modules: import name -> distribution. rosdistro has pip-only rules
#: for filterpy (python3-filterpy-pip), canopen (canopen-pip) and control (python-control-pip);
#: they are not used (see package.xml's comment).
MODULES: dict[str, Dist] = {
    'can': Dist('python3-can', 'python-can'),
    'catkin_pkg': Dist('python3-catkin-pkg-modules', 'catkin-pkg'),
    'matplotlib': Dist('python3-matplotlib', 'matplotlib'),
    'mypy': Dist('python3-mypy', 'mypy'),
    'numpy': Dist('python3-numpy', 'numpy'),
    'pytest': Dist('python3-pytest', 'pytest'),
    'scipy': Dist('python3-scipy', 'scipy'),
    'serial': Dist('python3-serial', 'pyserial'),
    'setuptools': Dist('python3-setuptools', 'setuptools'),
    'yaml': Dist('python3-yaml', 'PyYAML'),
    'canopen': Dist(None, 'canopen'),
    'control': Dist(None, 'control'),
    'filterpy': Dist(None, 'filterpy'),
    'foxglove': Dist(None, 'foxglove-sdk'),
    'mcap': Dist(None, 'mcap'),
    'mcap_ros2': Dist(None, 'mcap-ros2-support'),
    'rosbags': Dist(None, 'rosbags'),
}


@dataclass(frozen=True)
class Evidence:
    """A dependency used without an import: the file (a glob) and the text that shows it."""

    glob: str
    text: str


#: Needed at run time, not imported: PyPI name -> evidence. zstandard is mcap's zstd codec;
#: the recorder writes zstd chunks by default.
RUN_WITHOUT_IMPORT: dict[str, Evidence] = {
    'zstandard': Evidence('his_control/recording/bag_writer.py', 'CompressionType.ZSTD'),
}
#: Run at run time as a command, not imported: key -> evidence (`ros2 launch his_control ...`).
RUN_TOOLS: dict[str, Evidence] = {
    'ros2launch': Evidence('launch/*.launch.py', 'def generate_launch_description'),
}
_TESTS = 'test/**/*.py'
#: Run by the tests as commands, not imported: key -> evidence (this file itself is not
#: searched). The ros2 verbs: test/ros2_tools.py's Cli runs ``ros2 VERB ...``.
TEST_TOOLS: dict[str, Evidence] = {
    'python3-flake8': Evidence(_TESTS, "'-m', 'flake8'"),
    'python3-colcon-common-extensions': Evidence(_TESTS, "'colcon'"),
    'ros2cli': Evidence(_TESTS, "'bin' / 'ros2'"),
    'ros2lifecycle': Evidence(_TESTS, "('lifecycle', 'set'"),
    'ros2param': Evidence(_TESTS, "('param', 'describe'"),
    'ros2pkg': Evidence(_TESTS, "('pkg', 'executables'"),
    'ros2run': Evidence(_TESTS, "'run', 'his_control'"),
    'ros2service': Evidence(_TESTS, "('service', 'call'"),
    'ros2topic': Evidence(_TESTS, "('topic', 'echo'"),
}

#: The canonical Apache License 2.0 text (apache.org LICENSE-2.0.txt), 11358 bytes.
APACHE_2_SHA256 = 'cfc7749b96f63bd31c3c42b5c471bf756814053e847c10f3eb003417bc523d30'


# --- reading the sources ------------------------------------------------------------------

def _files(root: Path, globs: tuple[str, ...]) -> list[Path]:
    return sorted({p for g in globs for p in root.glob(g) if p.is_file()})


def top_level_imports(path: Path) -> set[str]:
    """Top-level names of the absolute imports in a file (in functions too, and constant
    ``__import__``, ``importlib.import_module`` and ``pytest.importorskip`` calls)."""
    tree = ast.parse(path.read_text(), str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name.split('.')[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split('.')[0])
        elif isinstance(node, ast.Call) and node.args \
                and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, 'id', '')
            if name in ('__import__', 'import_module', 'importorskip'):
                names.add(node.args[0].value.split('.')[0])
    return names


def third_party_imports(root: Path, globs: tuple[str, ...]) -> dict[str, set[str]]:
    """Third-party top-level module -> files importing it (not stdlib, not the package, not a
    module of the scanned folders outside the package, such as conftest or bench's helpers)."""
    files = _files(root, globs)
    local = {PACKAGE} | {p.stem for p in files if p.relative_to(root).parts[0] != PACKAGE}
    found: dict[str, set[str]] = {}
    for path in files:
        for name in top_level_imports(path):
            if name in sys.stdlib_module_names or name in local:
                continue
            found.setdefault(name, set()).add(str(path.relative_to(root)))
    return found


def evidence_holds(root: Path, evidence: Evidence) -> bool:
    here = Path(__file__).resolve()
    return any(evidence.text in p.read_text() for p in _files(root, (evidence.glob,))
               if p.resolve() != here)


def requirement_names(path: Path) -> set[str]:
    """The distributions requirements.txt names, normalised (PEP 503)."""
    names = set()
    for line in path.read_text().splitlines():
        line = line.split('#')[0].strip()
        if line:
            names.add(normalise(re.split(r'[\s\[<>=!~;]', line)[0]))
    return names


def normalise(name: str) -> str:
    return re.sub(r'[-_.]+', '-', name).lower()


# --- reading package.xml ------------------------------------------------------------------

@dataclass
class Manifest:
    """The dependencies package.xml declares."""

    exec_keys: set[str] = field(default_factory=set)
    test_keys: set[str] = field(default_factory=set)
    build_keys: set[str] = field(default_factory=set)
    pip_only: set[str] = field(default_factory=set)
    pip_only_test: set[str] = field(default_factory=set)


def read_manifest(path: Path) -> Manifest:
    """Dependencies by kind; the pip-only names from the ``pip-only:`` and ``pip-only-test:``
    lines of its comments."""
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    root = ET.parse(path, parser).getroot()
    found = Manifest()
    kinds = {'exec_depend': [found.exec_keys], 'run_depend': [found.exec_keys],
             'test_depend': [found.test_keys], 'build_depend': [found.build_keys],
             'buildtool_depend': [found.build_keys],
             'depend': [found.exec_keys, found.test_keys, found.build_keys]}
    for element in root.iter():
        if element.tag is ET.Comment:
            for line in (element.text or '').splitlines():
                label, _, rest = line.strip().partition(':')
                if label == 'pip-only':
                    found.pip_only |= set(rest.split())
                elif label == 'pip-only-test':
                    found.pip_only_test |= set(rest.split())
        elif isinstance(element.tag, str) and element.tag in kinds:
            for bucket in kinds[element.tag]:
                bucket.add((element.text or '').strip())
    return found


# --- the checker ---------------------------------------------------------------------------

@dataclass
class Tables:
    """What the checker knows (the module's tables; synthetic ones in the checker's tests)."""

    keys: Mapping[str, str] = field(default_factory=lambda: KEYS)
    ros_modules: frozenset[str] = ROS_MODULES
    modules: Mapping[str, Dist] = field(default_factory=lambda: MODULES)
    run_without_import: Mapping[str, Evidence] = field(default_factory=lambda: RUN_WITHOUT_IMPORT)
    run_tools: Mapping[str, Evidence] = field(default_factory=lambda: RUN_TOOLS)
    test_tools: Mapping[str, Evidence] = field(default_factory=lambda: TEST_TOOLS)


def check_package(root: Path, tables: Tables | None = None) -> list[str]:
    """Every mismatch between package.xml and the package's imports under ``root``."""
    t = tables or Tables()
    manifest = read_manifest(root / 'package.xml')
    requirements = requirement_names(root / 'requirements.txt')
    run = third_party_imports(root, RUN_GLOBS)
    test_only = {m: f for m, f in third_party_imports(root, TEST_GLOBS).items() if m not in run}
    build = third_party_imports(root, BUILD_GLOBS)
    problems: list[str] = []
    used: dict[str, set[str]] = {k: set() for k in ('exec', 'test', 'build', 'pip', 'pip-test')}

    def need(module: str, files: set[str], keys: set[str], kind: str, pip: set[str] | None,
             pip_kind: str) -> None:
        where = ', '.join(sorted(files)[:3])
        if module in t.ros_modules:
            used[kind].add(module)
            if module not in keys:
                problems.append(f'ROS package {module} ({where}) is not declared ({kind})')
            return
        dist = t.modules.get(module)
        if dist is None:
            if module.endswith(('_msgs', '_srvs', '_interfaces')):
                problems.append(f'{module} ({where}) looks like a ROS package: check it is one '
                                'of Jazzy, add it to ROS_MODULES and KEYS and declare it')
            else:
                problems.append(f'third-party module {module} ({where}) has no entry in '
                                'MODULES: add its rosdep key or PyPI name')
            return
        if dist.key is not None:
            used[kind].add(dist.key)
            if dist.key not in keys:
                problems.append(f'{module} ({where}): {dist.key} is not declared ({kind})')
        elif pip is None:
            problems.append(f'{module} ({where}) has no rosdep key, needed ({kind})')
        else:
            used[pip_kind].add(dist.pypi)
            if dist.pypi not in pip:
                problems.append(f'{module} ({where}): {dist.pypi} is not in package.xml\'s '
                                f'{pip_kind}-only list')
        if kind == 'exec' and normalise(dist.pypi) not in requirements:
            problems.append(f'{module} ({where}): {dist.pypi} is not in requirements.txt')

    for module, files in sorted(run.items()):
        need(module, files, manifest.exec_keys, 'exec', manifest.pip_only, 'pip')
    for module, files in sorted(test_only.items()):
        need(module, files, manifest.test_keys | manifest.exec_keys, 'test',
             manifest.pip_only_test | manifest.pip_only, 'pip-test')
    for module, files in sorted(build.items()):
        need(module, files, manifest.build_keys, 'build', None, '')

    for pypi, evidence in sorted(t.run_without_import.items()):
        if evidence_holds(root, evidence):
            used['pip'].add(pypi)
            if pypi not in manifest.pip_only:
                problems.append(f"{pypi} (needed: {evidence.glob}) is not in package.xml's "
                                'pip-only list')
            if normalise(pypi) not in requirements:
                problems.append(f'{pypi} (needed: {evidence.glob}) is not in requirements.txt')
    for kind, tools, keys in (('exec', t.run_tools, manifest.exec_keys),
                              ('test', t.test_tools, manifest.test_keys)):
        for key, evidence in sorted(tools.items()):
            if evidence_holds(root, evidence):
                used[kind].add(key)
                if key not in keys:
                    problems.append(f'{key} (run by {evidence.glob}) is not declared ({kind})')

    declared = (('exec', manifest.exec_keys), ('test', manifest.test_keys),
                ('build', manifest.build_keys), ('pip', manifest.pip_only),
                ('pip-test', manifest.pip_only_test))
    for kind, names in declared:
        for name in sorted(names - used[kind]):
            problems.append(f'{name} is declared ({kind}) but nothing imports or runs it')
    for kind, names in declared[:3]:
        for key in sorted(names):
            if key not in t.keys:
                problems.append(f'{key} ({kind}) is not a key verified against rosdistro (KEYS)')
            if key.endswith('-pip'):
                problems.append(f'{key} ({kind}) is a pip rule: list it as pip-only instead')
    return problems


# --- the package itself --------------------------------------------------------------------

def test_package_xml_matches_the_imports() -> None:
    problems = check_package(ROOT)
    assert not problems, '\n'.join(problems)


def test_package_xml_is_valid_for_ros_tools() -> None:
    """catkin_pkg (what colcon, rosdep and bloom read package.xml with) parses and validates it."""
    from catkin_pkg.package import parse_package
    package = parse_package(str(ROOT / 'package.xml'))
    package.validate()
    assert package.name == PACKAGE and package.package_format == 3
    assert [str(lic) for lic in package.licenses] == ['Apache-2.0']


def test_maintainer_is_the_one_of_setup_py() -> None:
    maintainer = ET.parse(ROOT / 'package.xml').getroot().find('maintainer')
    assert maintainer is not None and maintainer.text
    setup = _setup_keywords(ROOT / 'setup.py')
    assert setup['maintainer'] == maintainer.text.strip()
    assert setup['maintainer_email'] == maintainer.get('email')
    assert re.fullmatch(r'[^@\s]+@[^@\s]+\.[a-z]+', maintainer.get('email', ''))
    assert setup['license'] == 'Apache-2.0'


def _setup_keywords(path: Path) -> dict[str, object]:
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, 'id', '') == 'setup':
            return {k.arg: k.value.value for k in node.keywords
                    if k.arg and isinstance(k.value, ast.Constant)}
    raise AssertionError(f'{path}: no setup() call')


def test_license_file_is_the_declared_license() -> None:
    text = (ROOT / 'LICENSE').read_text()
    assert [line.strip() for line in text.splitlines()[1:4]] == [
        'Apache License', 'Version 2.0, January 2004', 'http://www.apache.org/licenses/']
    assert hashlib.sha256(text.encode()).hexdigest() == APACHE_2_SHA256, \
        'LICENSE is not the verbatim Apache License 2.0 text'


def test_the_doc_lists_every_dependency() -> None:
    doc = (ROOT / 'doc' / 'ros_package.md').read_text()
    manifest = read_manifest(ROOT / 'package.xml')
    names = (manifest.exec_keys | manifest.test_keys | manifest.build_keys | manifest.pip_only
             | manifest.pip_only_test)
    missing = sorted(n for n in names if f'`{n}`' not in doc)
    assert not missing, f'doc/ros_package.md does not mention {missing}'


# --- the checker on synthetic packages -----------------------------------------------------

_SYNTH_TABLES = Tables(
    keys={'rclpy': 'synthetic', 'sensor_msgs': 'synthetic', 'python3-numpy': 'synthetic',
          'python3-pytest': 'synthetic', 'python3-flake8': 'synthetic',
          'python3-scipy': 'synthetic'},
    ros_modules=frozenset({'rclpy', 'sensor_msgs'}),
    modules={'numpy': Dist('python3-numpy', 'numpy'), 'scipy': Dist('python3-scipy', 'scipy'),
             'pytest': Dist('python3-pytest', 'pytest'), 'mcap': Dist(None, 'mcap'),
             'control': Dist(None, 'control')},
    run_without_import={'zstandard': Evidence('his_control/writer.py', "'zstd'")},
    run_tools={},
    test_tools={'python3-flake8': Evidence('test/test_lint.py', "'flake8'")},
)

_GOOD_XML = """<?xml version="1.0"?>
<package format="3">
  <name>his_control</name>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- pip-only: mcap zstandard -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-flake8</test_depend>
  <!--
       pip-only-test: control -->
</package>
"""
_GOOD_SOURCES = {
    'his_control/__init__.py': '',
    'his_control/node.py': 'import rclpy\nimport numpy as np\nimport json\n'
                           'def f():\n    from sensor_msgs.msg import JointState\n',
    'his_control/writer.py': 'from mcap.writer import Writer\nCOMPRESSION = \'zstd\'\n',
    'test/conftest.py': 'import pytest\n',
    'test/test_lint.py': "import subprocess\nimport conftest\n"
                         "subprocess.run(['python', '-m', 'flake8'])\n",
    'test/test_lqr.py': 'import control\nimport numpy\nfrom his_control import node\n',
    'setup.py': 'from glob import glob\n',
}


def _synthetic(tmp_path: Path, xml: str = _GOOD_XML,
               requirements: str = 'numpy\nmcap>=1\nzstandard==1  # codec\n',
               sources: Mapping[str, str] | None = None) -> list[str]:
    """The checker's problems with a synthetic package (the good one, changed as given)."""
    files = {**_GOOD_SOURCES, **(sources or {})}
    for name, text in files.items():
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    (tmp_path / 'package.xml').write_text(xml)
    (tmp_path / 'requirements.txt').write_text(requirements)
    return check_package(tmp_path, _SYNTH_TABLES)


def test_checker_passes_a_matching_package(tmp_path: Path) -> None:
    assert _synthetic(tmp_path) == []


def test_checker_finds_a_lazy_ros_import_not_declared(tmp_path: Path) -> None:
    xml = _GOOD_XML.replace('  <exec_depend>sensor_msgs</exec_depend>\n', '')
    problems = _synthetic(tmp_path, xml)
    assert problems == ['ROS package sensor_msgs (his_control/node.py) is not declared (exec)']


def test_checker_finds_a_declared_key_never_imported(tmp_path: Path) -> None:
    xml = _GOOD_XML.replace('<exec_depend>rclpy</exec_depend>',
                            '<exec_depend>rclpy</exec_depend><exec_depend>python3-scipy'
                            '</exec_depend>')
    assert _synthetic(tmp_path, xml) == [
        'python3-scipy is declared (exec) but nothing imports or runs it']


def test_checker_finds_an_unknown_module(tmp_path: Path) -> None:
    lazy = 'def g():\n    import transforms3d\n'
    problems = _synthetic(tmp_path, sources={'his_control/extra.py': lazy})
    assert len(problems) == 1 and 'transforms3d (his_control/extra.py) has no entry' in problems[0]


def test_checker_finds_a_run_time_import_declared_only_for_tests(tmp_path: Path) -> None:
    problems = _synthetic(tmp_path, sources={'his_control/extra.py': 'import pytest\n'})
    assert problems == [
        'pytest (his_control/extra.py): python3-pytest is not declared (exec)',
        'pytest (his_control/extra.py): pytest is not in requirements.txt',
        'python3-pytest is declared (test) but nothing imports or runs it']


def test_checker_finds_a_pip_only_module_undeclared_or_unpinned(tmp_path: Path) -> None:
    xml = _GOOD_XML.replace('pip-only: mcap zstandard', 'pip-only: zstandard')
    assert _synthetic(tmp_path, xml, requirements='numpy\nzstandard\n') == [
        "mcap (his_control/writer.py): mcap is not in package.xml's pip-only list",
        'mcap (his_control/writer.py): mcap is not in requirements.txt']


def test_checker_finds_a_test_only_import_undeclared(tmp_path: Path) -> None:
    xml = _GOOD_XML.replace('pip-only-test: control', 'pip-only-test:')
    assert _synthetic(tmp_path, xml) == [
        "control (test/test_lqr.py): control is not in package.xml's pip-test-only list"]


def test_checker_finds_a_tool_declared_but_no_longer_run(tmp_path: Path) -> None:
    problems = _synthetic(tmp_path, sources={'test/test_lint.py': 'import conftest\n'})
    assert problems == ['python3-flake8 is declared (test) but nothing imports or runs it']


def test_checker_finds_an_indirect_need_and_an_unverified_or_pip_key(tmp_path: Path) -> None:
    xml = _GOOD_XML.replace('pip-only: mcap zstandard', 'pip-only: mcap').replace(
        '<test_depend>python3-pytest</test_depend>',
        '<test_depend>python3-pytest</test_depend><test_depend>python3-foo-pip</test_depend>')
    problems = _synthetic(tmp_path, xml, sources={'test/test_foo.py': 'import foo\n'})
    assert "zstandard (needed: his_control/writer.py) is not in package.xml's pip-only list" \
        in problems
    assert 'python3-foo-pip (test) is not a key verified against rosdistro (KEYS)' in problems
    assert 'python3-foo-pip (test) is a pip rule: list it as pip-only instead' in problems
    assert any(p.startswith('third-party module foo (test/test_foo.py)') for p in problems)
