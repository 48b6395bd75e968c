"""The main job's run folder: its manifest read back, refused when damaged, stages named."""
from __future__ import annotations

from pathlib import Path

import pytest

from his_control.analysis.run_report import (MANIFEST, RunFolderError, RunManifest,
                                             build_report, load_manifest)


def test_the_manifest_reads_back_as_written(tmp_path: Path) -> None:
    m = RunManifest('hardware', started_utc='2026-12-21T09:00:00Z', args={'duration': 8.0})
    a = m.new_stage('fvi', 'open-loop', controller='passive')
    b = m.new_stage('drop', 'moderate', mode='step', preset='moderate', controller='active',
                    duration_s=8.0)
    a.status, b.status = 'done', 'failed: the drop was never seen'
    m.save(tmp_path)
    back = load_manifest(tmp_path)
    assert back == m
    assert [s.bag for s in back.stages] == ['bags/01_fvi_open_loop',
                                            'bags/02_drop_step_moderate']
    assert not list(tmp_path.glob('.*.tmp'))          # written whole, then renamed


def test_a_stage_run_again_gets_its_own_bag_and_the_newest_done_counts(tmp_path: Path) -> None:
    m = RunManifest('sim')
    first = m.new_stage('drop', 'passive', mode='step')
    other = m.new_stage('drop', 'passive', mode='release')
    again = m.new_stage('drop', 'passive', mode='step')
    failed = m.new_stage('drop', 'passive', mode='step')
    assert again.name == 'drop_step_passive_2' and failed.name == 'drop_step_passive_3'
    assert len({s.bag for s in m.stages}) == 4
    first.status = other.status = again.status = 'done'
    failed.status = 'failed: interrupted'
    assert m.latest() == [other, again]


@pytest.mark.parametrize('text, why', [
    ('', 'not a run manifest'),
    ('his_experiment: {rig: moon}\nstages: []\n', "rig 'moon'"),
    ('his_experiment: {rig: sim}\nstages:\n- {name: a, kind: bounce, label: x, bag: b}\n',
     "kind 'bounce'"),
    ('his_experiment: {rig: sim}\nstages:\n- {name: a, kind: drop, label: x, bag: ../x}\n',
     'not inside the run folder'),
    ('his_experiment: {rig: sim}\nstages:\n- {name: a, kind: drop, label: x, bag: /etc}\n',
     'not inside the run folder'),
    ('his_experiment: {rig: sim}\nstages:\n- {name: a, kind: drop, label: x, bag: b, '
     'colour: red}\n', 'colour'),
])
def test_a_damaged_manifest_is_refused_in_one_line(tmp_path: Path, text: str, why: str) -> None:
    (tmp_path / MANIFEST).write_text(text)
    with pytest.raises(RunFolderError, match=why) as exc:
        load_manifest(tmp_path)
    assert '\n' not in str(exc.value)


def test_a_folder_without_a_manifest_or_finished_stage_gives_no_report(tmp_path: Path) -> None:
    with pytest.raises(RunFolderError, match='not a his_experiment run folder'):
        build_report(tmp_path, tmp_path / 'out')
    m = RunManifest('sim')
    m.new_stage('drop', 'passive', mode='step')
    m.save(tmp_path)
    with pytest.raises(RunFolderError, match='no stage finished'):
        build_report(tmp_path, tmp_path / 'out')
    assert not (tmp_path / 'out').exists()
