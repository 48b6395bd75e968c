"""A parameter-file section whose node key is misspelled is reported, never silently lost.

(Issue 13.) ``sim_rigg:`` beside a ``/**`` section was skipped without a word by the offline
loader (and by rclpy); now one line names the key and the expected node name.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import pytest

from his_control.core.errors import ConfigError
from his_control.core.params import ParamFileWarning, load_node_yaml, misspelled_sections

ROOT = Path(__file__).resolve().parents[2]
WILD_AND_TYPO = ('/**:\n  ros__parameters:\n    publish_rate_hz: 200.0\n'
                 'sim_rigg:\n  ros__parameters:\n    physics_rate_hz: 2000.0\n')


def test_a_misspelled_section_beside_a_wildcard_warns(tmp_path: Path) -> None:
    path = tmp_path / 'params.yaml'
    path.write_text(WILD_AND_TYPO)
    lines: list[str] = []
    values = load_node_yaml(path, 'sim_rig', lines.append)
    assert values == {'publish_rate_hz': 200.0}, 'the typo section is still not read'
    assert lines == [f"parameter file {path}: section 'sim_rigg' is not read for node "
                     "'sim_rig' (did you mean 'sim_rig'?): its parameters are ignored"]
    with pytest.warns(ParamFileWarning, match="section 'sim_rigg' .*did you mean 'sim_rig'"):
        load_node_yaml(path, 'sim_rig')


def test_a_misspelled_only_section_is_refused_with_the_hint(tmp_path: Path) -> None:
    path = tmp_path / 'params.yaml'
    path.write_text('sim_rigg:\n  ros__parameters:\n    physics_rate_hz: 2000.0\n')
    with pytest.raises(ConfigError) as err:
        load_node_yaml(path, 'sim_rig', lambda line: None)
    text = str(err.value)
    assert '\n' not in text and 'no section for node sim_rig (sections: sim_rigg)' in text
    assert "did you mean 'sim_rig'?" in text


def test_sections_of_other_nodes_are_no_typos() -> None:
    keys = ['/**', 'sim_rig', 'lvdt_left', 'lvdt_right', 'lqr_controller', '/rig2/sim_rig',
            'roll_estimator', 'my_logger']
    assert misspelled_sections(keys, 'sim_rig') == []
    assert misspelled_sections(['lvdt_right', 'lvdt_lfet'], 'lvdt_left') == [
        "section 'lvdt_lfet' is not read for node 'lvdt_left' (did you mean 'lvdt_left'?): "
        'its parameters are ignored']
    # Fully qualified node names (a node in a namespace) compare by their last part.
    assert len(misspelled_sections(['/rig1/roll_estimater'], '/rig1/roll_estimator')) == 1


def test_the_shipped_config_files_load_without_warnings() -> None:
    nodes = {'sim_rig.yaml': ['sim_rig'], 'lvdt_driver.yaml': ['lvdt_left', 'lvdt_right'],
             'roll_estimator.yaml': ['roll_estimator'], 'lqr_controller.yaml': ['lqr_controller'],
             'fvi_sweep.yaml': ['fvi_sweep']}
    with warnings.catch_warnings():
        warnings.simplefilter('error', ParamFileWarning)
        for name, node_names in nodes.items():
            for node in node_names:
                assert load_node_yaml(ROOT / 'config' / name, node)


def test_lqr_design_says_which_section_it_ignored(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from his_control.analysis.lqr_design import main
    cfg = tmp_path / 'ctrl.yaml'
    cfg.write_text('lqr_controller:\n  ros__parameters:\n    mode: passive\n'
                   'lqr_controler:\n  ros__parameters:\n    design:\n      preset: custom\n')
    assert main(['--controller-config', str(cfg), '--out', str(tmp_path / 'out')]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if 'warning' in line]
    assert err == [f"his_lqr_design: warning: parameter file {cfg}: section 'lqr_controler' "
                   "is not read for node 'lqr_controller' (did you mean 'lqr_controller'?): "
                   'its parameters are ignored']


def test_a_section_for_the_node_in_any_namespace_is_read(tmp_path: Path) -> None:
    """``/**/<node>``: how rcl matches a node in any namespace (``-r __ns:=/rig1``)."""
    path = tmp_path / 'ns.yaml'
    path.write_text('/**/roll_estimator:\n  ros__parameters:\n    gate_sigma: 4.0\n'
                    'roll_estimator:\n  ros__parameters:\n    jump_sigma: 6.0\n')
    assert load_node_yaml(path, 'roll_estimator') == {'gate_sigma': 4.0, 'jump_sigma': 6.0}
