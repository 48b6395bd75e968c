"""Malformed input to every node executable: exit 2, one line naming it, nothing changed.

(Issue 9.) Each executable runs as its own process on a private domain with a bad parameter
file or ``-p``; the runs go two at a time (they only start up and refuse) so the file stays
fast; each gets 60 s (three at once with 20 s each was too tight on a loaded 2-core machine).
Run-time changes out of range are made in-process on a running node: refused with a reason,
the old value kept, the node still working. Cases covered in the nodes' own test files (e.g.
``test_lvdt_driver_node``, ``test_sim_rig_node::test_parameter_changes``) are not repeated.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Iterator

import pytest
from conftest import spin_until

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402

from his_control.domains import claim_domain  # noqa: E402
from his_control.recording.bag_writer import BagWriter  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
STEP = ROOT / 'bags' / 'reference' / 'passive_step'
UNSTABLE = 'num: [1.0]\nden: [1.0, -1.0, 100.0]\ninput_unit: N*m\noutput_unit: rad\n'
IMPROPER = 'num: [1.0, 2.0, 3.0]\nden: [1.0, 1.0]\ninput_unit: N*m\noutput_unit: rad\n'
TIMEOUT_S = 60.0


def _file(node: str, body: str) -> str:
    """A node-keyed parameter file; ``body`` is the ros__parameters mapping (4 spaces)."""
    return f'{node}:\n  ros__parameters:\n    ' + body.replace('\n', '\n    ') + '\n'


#: id -> (executable, parameter file text or None, extra --ros-args, words of the one line)
CASES: dict[str, tuple[str, str | None, list[str], tuple[str, ...]]] = {
    # unreadable parameter files and overrides: rcl refuses them in rclpy.init
    'sim_rig-syntax': ('sim_rig', 'sim_rig:\n  ros__parameters:\n    publish_rate_hz: [\n', [],
                       ('cannot parse', 'params.yaml')),
    'lvdt_driver-top-level-list': ('lvdt_driver', '- side\n- left\n', [],
                                   ('cannot parse', 'params.yaml')),
    'sim_rig-bad-override': ('sim_rig', None, ['-p', 'publish_rate_hz:=['],
                             ('cannot parse', 'publish_rate_hz')),
    # autostart with a model the design refuses: the start is refused, not a traceback
    'lqr_controller-autostart-bad-model': ('lqr_controller', None, [
        '-p', 'autostart:=true', '-p', 'model_file:=IMPROPER'], ('autostart', 'improper')),
    # unknown parameter names: rclpy alone would ignore them
    'sim_rig-unknown': ('sim_rig', _file('sim_rig', 'publish_rate: 100.0'), [],
                        ('unknown parameter', 'publish_rate (did you mean publish_rate_hz?)')),
    'lvdt_driver-unknown': ('lvdt_driver', _file('lvdt_driver', 'side: left\nstroke: 0.1'),
                            [], ('unknown parameter', 'stroke')),
    'roll_estimator-unknown': ('roll_estimator', _file('roll_estimator', 'gate: 3.0'), [],
                               ('unknown parameter', 'gate')),
    'lqr_controller-unknown': ('lqr_controller',
                               _file('lqr_controller', 'design:\n  preset_name: moderate'),
                               [], ('unknown parameter', 'design.preset_name')),
    'fvi_sweep-unknown': ('fvi_sweep', None, ['-p', 'amplitude:=2.0'],
                          ('unknown parameter', 'amplitude')),
    'mcap_recorder-unknown': ('mcap_recorder', None, ['-p', 'topics:=a', '-p', 'ouptut:=x'],
                              ('unknown parameter', 'ouptut')),
    'bag_player-unknown': ('bag_player', None, ['-p', f'bag:={STEP}', '-p', 'speed:=2.0'],
                           ('unknown parameter', 'speed')),
    # wrong types
    'sim_rig-type': ('sim_rig', _file('sim_rig', 'publish_rate_hz: fast'), [],
                     ('publish_rate_hz', 'DOUBLE')),
    'roll_estimator-int-for-double': ('roll_estimator', _file('roll_estimator',
                                                              'gate_sigma: 3'), [],
                                      ('gate_sigma', 'INTEGER')),
    'lqr_controller-type': ('lqr_controller', _file('lqr_controller', 'mode: [1, 2]'), [],
                            ('mode',)),
    'fvi_sweep-type': ('fvi_sweep', _file('fvi_sweep', 'count: many'), [], ('count',)),
    'bag_player-type': ('bag_player', _file('bag_player', f'bag: {STEP}\nloop: 3'), [],
                        ('loop',)),
    # zero and negative rates and noise values
    'sim_rig-zero-rate': ('sim_rig', _file('sim_rig', 'publish_rate_hz: 0.0'), [],
                          ('publish_rate_hz',)),
    'sim_rig-negative-noise': ('sim_rig', _file('sim_rig', 'lvdt:\n  noise_std_v: -0.01'), [],
                               ('lvdt.noise_std_v',)),
    'lvdt_driver-zero-rate': ('lvdt_driver', None, ['-p', 'side:=left', '-p',
                                                    'sample_rate_hz:=0.0'],
                              ('sample_rate_hz',)),
    'roll_estimator-zero-noise': ('roll_estimator', None, ['-p', 'measurement_noise_rad:=0.0'],
                                  ('measurement_noise_rad', 'greater than 0')),
    'roll_estimator-negative-noise': ('roll_estimator', None,
                                      ['-p', 'process_noise_nm_sqrt_s:=-1.0'],
                                      ('process_noise_nm_sqrt_s',)),
    'fvi_sweep-zero-rate': ('fvi_sweep', None, ['-p', 'sample_rate_hz:=0.0'],
                            ('sample_rate_hz',)),
    'bag_player-zero-rate': ('bag_player', None, ['-p', f'bag:={STEP}', '-p', 'rate:=0.0'],
                             ('rate',)),
    'mcap_recorder-zero-chunk': ('mcap_recorder', None, ['-p', 'topics:=a', '-p',
                                                         'chunk_interval_s:=0.0'],
                                 ('chunk_interval_s',)),
    # unknown presets and choices
    'lqr_controller-preset': ('lqr_controller', None, ['-p', 'design.preset:=reckless'],
                              ('design.preset', 'moderate, aggressive, custom')),
    'sim_rig-plant': ('sim_rig', None, ['-p', 'plant:=rocket'], ('plant',)),
    'mcap_recorder-compression': ('mcap_recorder', None, ['-p', 'topics:=a', '-p',
                                                          'compression:=brotli'],
                                  ('compression',)),
    'mcap_recorder-regex': ('mcap_recorder', _file('mcap_recorder', "topic_regex: '['"), [],
                            ('topic_regex', 'not a regular expression')),
    # models: unstable, not proper, wrong orders
    'sim_rig-unstable': ('sim_rig', None, ['-p', 'model_file:=UNSTABLE'], ('unstable',)),
    'roll_estimator-unstable': ('roll_estimator', None, ['-p', 'model_file:=UNSTABLE'],
                                ('not stable',)),
    'roll_estimator-improper': ('roll_estimator', None, ['-p', 'model_file:=IMPROPER'],
                                ('improper',)),
    'fvi_sweep-orders': ('fvi_sweep', None, ['-p', 'fit.num_order:=3'],
                         ('fit.num_order', 'improper')),
    'fvi_sweep-reference': ('fvi_sweep', None, ['-p', 'reference_model:=IMPROPER'],
                            ('improper',)),
    'fvi_sweep-missing-reference': ('fvi_sweep', None, ['-p', 'reference_model:=/no/m.yaml',
                                                        '-p', 'autostart:=true'],
                                    ('cannot read model file',)),
    'fvi_sweep-plan': ('fvi_sweep', None, ['-p', 'excitation:=multisine', '-p', 'count:=40',
                                           '-p', 'f_min_hz:=1.0'], ('40 lines',)),
    # bags
    'bag_player-missing': ('bag_player', None, ['-p', 'bag:=/no/such/bag'], ('no such bag',)),
    'bag_player-junk': ('bag_player', None, ['-p', 'bag:=JUNK'], ('no messages to replay',)),
    'bag_player-unknown-types': ('bag_player', None, ['-p', 'bag:=UNKNOWN_TYPES'],
                                 ('none of the selected types',)),
    'mcap_recorder-existing': ('mcap_recorder', None, ['-p', 'topics:=a', '-p',
                                                       'output:=EXISTING'],
                               ('already holds a bag',)),
}

#: Not yet: these need a change where the node is started (see the report of issue 9).


def _run(cmd: list[str], env: dict[str, str],
         timeout_s: float = TIMEOUT_S) -> tuple[int | str, str, str]:
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
        return proc.returncode, out, err
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        return 'still running', out, err


@pytest.fixture(scope='module')
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    w = tmp_path_factory.mktemp('bad_input')
    (w / 'unstable.yaml').write_text(UNSTABLE)
    (w / 'improper.yaml').write_text(IMPROPER)
    (w / 'junk.mcap').write_bytes(b'no mcap at all' * 20)
    with BagWriter(w / 'unknown_types') as bw:
        for i, name in enumerate(('nowhere_msgs/msg/Blob', '/Blob', 'os/path/join',
                                  'sensor_msgs/msg/NoSuchType')):
            bw.write_message(f'/t{i}', name, '', b'\x00\x01\x00\x00', 10**18 + i)
    shutil.copytree(STEP, w / 'existing')
    return w


def _substitute(args: list[str], work: Path) -> list[str]:
    subs = {'UNSTABLE': work / 'unstable.yaml', 'IMPROPER': work / 'improper.yaml',
            'JUNK': work / 'junk.mcap', 'UNKNOWN_TYPES': work / 'unknown_types',
            'EXISTING': work / 'existing'}
    out = []
    for a in args:
        for key, path in subs.items():
            a = a.replace(f':={key}', f':={path}')
        out.append(a)
    return out


def _exe(name: str) -> str:
    exe = Path(sys.executable).parent / name
    return str(exe) if exe.exists() else shutil.which(name) or name


@pytest.fixture(scope='module')
def results(work: Path) -> Iterator[dict[str, tuple[int | str, str, str]]]:
    """Every case of CASES, two at a time (the machine's two cores) on one private domain."""
    snapshot = {p.name: p.read_bytes() for p in (work / 'existing').iterdir()}
    with claim_domain() as claim:
        env = dict(os.environ, ROS_DOMAIN_ID=str(claim.domain_id), PYTHONUNBUFFERED='1',
                   RCUTILS_COLORIZED_OUTPUT='0',
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
        jobs = {}
        for case, (exe, text, args, _) in CASES.items():
            cmd = [_exe(exe), '--ros-args']
            if text is not None:
                path = work / case / 'params.yaml'
                path.parent.mkdir()
                path.write_text(text)
                cmd += ['--params-file', str(path)]
            jobs[case] = cmd + _substitute(args, work)
        with ThreadPoolExecutor(2) as pool:
            futures = {case: pool.submit(_run, cmd, env) for case, cmd in jobs.items()}
            out = {case: f.result() for case, f in futures.items()}
    out['_existing_unchanged'] = (0, str(snapshot == {p.name: p.read_bytes() for p in
                                                      (work / 'existing').iterdir()}), '')
    yield out


def _check(case: str, spec: tuple[str, str | None, list[str], tuple[str, ...]],
           result: tuple[int | str, str, str]) -> None:
    exe, _, _, words = spec
    rc, out, err = result
    assert rc == 2, (case, rc, out[-2000:], err[-2000:])
    # Fast DDS may add its own transport warnings to stdout: the node's line is the one
    # that starts with its name, and there is exactly one.
    lines = [line for line in out.splitlines() if line.startswith(f'{exe}: ')]
    assert len(lines) == 1, (case, out)
    for word in words:
        assert word in lines[0], (case, word, lines[0])
    assert 'Traceback' not in out + err, (case, err[-2000:])


@pytest.mark.parametrize('case', sorted(CASES))
def test_bad_start_configuration_exits_2_with_one_line(case: str, results: Any) -> None:
    _check(case, CASES[case], results[case])


def test_recorder_leaves_an_existing_bag_alone(results: Any) -> None:
    assert results['mcap_recorder-existing'][0] == 2
    assert results['_existing_unchanged'][1] == 'True'


def test_player_replays_a_truncated_bag_with_one_warning_and_leaves_it(
        tmp_path: Path) -> None:
    bag = tmp_path / 'cut'
    shutil.copytree(STEP, bag)
    f = next(bag.glob('*.mcap'))
    f.write_bytes(f.read_bytes()[:f.stat().st_size // 10])
    before = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in bag.iterdir()}
    with claim_domain() as claim:
        env = dict(os.environ, ROS_DOMAIN_ID=str(claim.domain_id), PYTHONUNBUFFERED='1',
                   RCUTILS_COLORIZED_OUTPUT='0',
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
        rc, out, err = _run([_exe('bag_player'), '--ros-args', '-p', f'bag:={bag}',
                             '-p', 'rate:=50.0', '-p', 'delay_s:=0.0'], env)
    # The replay reaches the end of what could be read, and the player exits cleanly.
    assert rc == 0 and 'end of the bag' in out + err, (rc, out, err)
    warnings = [line for line in (out + err).splitlines() if 'truncated' in line]
    assert len(warnings) == 1 and 'replaying what could be read' in warnings[0]
    assert 'Traceback' not in out + err
    assert {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in bag.iterdir()} == before


# --- run-time changes out of range, on running nodes -------------------------------------------
def _refused(node: Any, name: str, value: Any, why: str) -> None:
    before = node.get_parameter(name).value
    res = node.set_parameters([Parameter(name, value=value)])[0]
    assert not res.successful and why in res.reason, (name, res.reason)
    assert node.get_parameter(name).value == before


def test_controller_refuses_an_unstable_model_and_keeps_driving(ros_context: Any,
                                                                executor: Any,
                                                                tmp_path: Path) -> None:
    from test_lqr_controller_node import Harness
    bad = tmp_path / 'unstable.yaml'
    bad.write_text(UNSTABLE)
    h = Harness(ros_context, executor, autostart=True, mode='active')
    k = h.ctrl.controller.design.K.copy()
    _refused(h.ctrl, 'model_file', str(bad), 'not stable')
    _refused(h.ctrl, 'design.r', 0.0, 'design.r')
    _refused(h.ctrl, 'max_speed_rad_s', -1.0, 'max_speed_rad_s')
    assert (h.ctrl.controller.design.K == k).all()
    n = len(h.cmds)
    h.feed(0.3)
    h.drain()
    assert len(h.cmds) > n + 10 and any(u != 0.0 for _, u in h.cmds[n:])


def test_estimator_refuses_zero_noise_and_keeps_estimating(ros_context: Any,
                                                           executor: Any) -> None:
    from test_roll_estimator_node import (Probe, make_estimator, stream_on_sim_time,
                                          wait_connected)
    est = make_estimator(ros_context, executor, measurement_timeout_s=1.0,
                         invalid_timeout_s=2.0, use_sim_time=True)
    probe = Probe(ros_context, executor)
    wait_connected(executor, probe)
    r = est.core.filter.R.copy()
    _refused(est, 'measurement_noise_rad', 0.0, 'measurement_noise_rad')
    _refused(est, 'predict_rate_hz', 0.0, 'predict_rate_hz')
    _refused(est, 'gate_sigma', 'wide', '')
    assert (est.core.filter.R == r).all()
    n = len(probe.msgs['estimate'])
    stream_on_sim_time(probe, est, 100, lambda t: 0.01)     # on the probe's clock
    assert spin_until(executor, lambda: len(probe.msgs['estimate']) > n + 10, 5.0)
    assert probe.msgs['estimate'][-1].position[1] == 1.0     # still valid


def test_sweep_refuses_a_missing_reference_and_a_plan_that_cannot_fit(
        ros_context: Any, executor: Any, tmp_path: Path) -> None:
    from his_control.ros.fvi_sweep import FviSweepNode
    from rclpy.lifecycle import TransitionCallbackReturn
    fvi = FviSweepNode(context=ros_context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path))])
    executor.add_node(fvi)
    _refused(fvi, 'reference_model', str(tmp_path / 'missing.yaml'), 'cannot read model')
    res = fvi.set_parameters_atomically([Parameter('excitation', value='multisine'),
                                         Parameter('count', value=40),
                                         Parameter('f_min_hz', value=1.0)])
    assert not res.successful and '40 lines' in res.reason
    _refused(fvi, 'count', 0, 'count')
    assert fvi.binding.value.excitation == 'stepped' and fvi.binding.value.count == 20
    assert fvi.trigger_configure() == TransitionCallbackReturn.SUCCESS


def test_recorder_refuses_a_bad_regex_and_keeps_recording(ros_context: Any,
                                                          tmp_path: Path) -> None:
    from his_control.ros.mcap_recorder import McapRecorderNode
    rec = McapRecorderNode(context=ros_context, parameter_overrides=[
        Parameter('topics', value='live/a'), Parameter('output', value=str(tmp_path / 'b'))])
    try:
        _refused(rec, 'topic_regex', '[', 'not a regular expression')
        _refused(rec, 'exclude_regex', '(', 'not a regular expression')
        _refused(rec, 'chunk_size_kib', 0, 'chunk_size_kib')
        assert rec.binding.value.topic_regex == '' and rec.binding.value.topics == 'live/a'
    finally:
        rec.close()
    assert (tmp_path / 'b' / 'metadata.yaml').is_file()


def test_player_parameters_are_fixed_at_run_time(ros_context: Any) -> None:
    from his_control.ros.bag_player import BagPlayerNode
    player = BagPlayerNode(context=ros_context, parameter_overrides=[
        Parameter('bag', value=str(STEP)), Parameter('delay_s', value=5.0)])
    try:
        _refused(player, 'rate', 0.0, 'rate')
        _refused(player, 'rate', 2.0, 'read-only')
        assert player.binding.value.rate == 1.0
    finally:
        player.stop()
        player.destroy_node()
