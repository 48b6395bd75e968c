"""The offline drop-test report on the reference bags, damaged bags and a bag without truth."""
from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bag_damage import corrupt_chunk
from rosbags.typesys import Stores, get_typestore

from his_control.core.units import NS, stamp_ns
from his_control.analysis.drop_report import analyse, first_sudden_change, main
from his_control.recording.bag_reader import read_bag
from his_control.recording.bag_writer import BagWriter
from his_control.recording.schemas import full_schema

REFERENCE = Path(__file__).resolve().parents[2] / 'bags' / 'reference'
STEP = REFERENCE / 'passive_step'
RELEASE = REFERENCE / 'passive_release'


def test_reference_step_bag_gives_the_paper_peak() -> None:
    r = analyse(read_bag(STEP))
    assert (r.mode, r.source) == ('step', 'sim/truth')
    assert r.metrics.peak == pytest.approx(4.56, abs=0.05)
    assert r.metrics.settling_time_s is not None
    assert r.metrics.settling_time_s == pytest.approx(5.0, abs=0.2)
    assert r.t_s[-1] >= 7.9, 'the bag holds 8 s of rig time after the drop'
    # Passive rig: the actuator never moves; the circuits swing about their 200 kPa charge.
    assert r.travel_mm == pytest.approx(0.0, abs=1e-9)
    assert r.speed_rad_s == pytest.approx(0.0, abs=1e-9)
    assert 205.0 < r.peak_pressure_kpa < 260.0
    assert 'stage drop_step_passive' in r.description     # recorded by the main job


def test_reference_release_bag_settles_in_five_seconds() -> None:
    r = analyse(read_bag(RELEASE))
    assert (r.mode, r.source) == ('release', 'sim/truth')
    assert r.metrics.settling_time_s == pytest.approx(5.0, abs=0.1)
    assert r.roll_deg[0] == pytest.approx(4.56, abs=0.05)      # let go from the held angle
    assert r.metrics.final == 0.0


def test_cli_writes_plots_and_the_comparison_table(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(STEP), str(RELEASE), '--out', str(tmp_path / 'out')]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith('| passive_')]
    assert len(rows) == 2 and '| step |' in rows[0] and '| release |' in rows[1]
    assert (tmp_path / 'out' / 'drop_report.md').read_text().count('| passive_') == 2
    for name in ('passive_step', 'passive_release'):
        png = tmp_path / 'out' / f'{name}.png'
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 10_000


def test_damaged_bag_reports_what_could_be_read(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / 'cut'
    shutil.copytree(RELEASE, bag)
    f = next(bag.glob('*.mcap'))
    f.write_bytes(f.read_bytes()[:int(f.stat().st_size * 0.6)])
    assert main([str(bag), '--out', str(tmp_path / 'out')]) == 0
    captured = capsys.readouterr()
    errors = [line for line in captured.err.splitlines() if 'truncated' in line]
    assert len(errors) == 1 and 'Traceback' not in captured.err
    assert '| cut | release |' in captured.out


def test_nothing_readable_exits_non_zero(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    junk = tmp_path / 'junk.mcap'
    junk.write_bytes(b'\x00' * 100)
    # Unusable input exits 2 (it was 1: the README says 2 for every tool; issue 13).
    assert main([str(junk), str(tmp_path / 'missing'), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err
    assert 'Traceback' not in err and len(err.strip().splitlines()) == 3
    assert not (tmp_path / 'out').exists(), 'a refused input writes no output folder'


def test_first_sudden_change_finds_a_step_in_noise() -> None:
    rng = np.random.default_rng(3)
    y = rng.normal(0.0, 1e-4, 400)
    y[150:] += 0.05
    assert first_sudden_change(y) == 150
    assert first_sudden_change(rng.normal(0.0, 1e-4, 400)) is None


DT = 0.005
#: T0's poles -0.77 +/- 13.27j rad/s (DESIGN.md section 1).
SIGMA, OMEGA = 0.77, 13.27


def _measured_bag(path: Path, t: np.ndarray, y: np.ndarray) -> Path:
    """A bag with only roll/measured (rad), stamped 10 s + t."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    V3 = 'geometry_msgs/msg/Vector3Stamped'
    with BagWriter(path) as w:
        w.add_topic('/roll/measured', V3, full_schema(V3))
        for ti, yi in zip(t, y):
            ns = int(round((10.0 + ti) * NS))
            msg = ts.types[V3](header=ts.types['std_msgs/msg/Header'](
                stamp=ts.types['builtin_interfaces/msg/Time'](sec=ns // NS, nanosec=ns % NS),
                frame_id='roll'), vector=ts.types['geometry_msgs/msg/Vector3'](
                x=float(yi), y=0.0, z=0.0))
            w.write('/roll/measured', bytes(ts.serialize_cdr(msg, V3)), ns)
    return path


def _free(after: np.ndarray) -> np.ndarray:
    """Free response of the lightly damped pair from 1 at rest."""
    return np.exp(-SIGMA * after) * (np.cos(OMEGA * after) + SIGMA / OMEGA *
                                     np.sin(OMEGA * after))


def test_measured_roll_without_truth(tmp_path: Path) -> None:
    """A noisy step response in roll/measured only: the drop is found from it."""
    rng = np.random.default_rng(11)
    t_drop = 1.0
    t = np.arange(0.0, 9.0, DT)
    after = np.clip(t - t_drop, 0.0, None)
    y = np.where(t > t_drop, np.radians(2.48) * (1 - _free(after)), 0.0)
    y = y + rng.normal(0.0, 1.4e-4, t.size)
    r = analyse(read_bag(_measured_bag(tmp_path / 'measured', t, y)))
    assert (r.mode, r.source) == ('step', 'roll/measured')
    assert (r.drop_ns / NS - 10.0) == pytest.approx(t_drop, abs=3 * DT)
    assert r.metrics.peak == pytest.approx(math.degrees(float(np.max(y))), abs=0.05)
    assert r.metrics.settling_time_s is not None and 3.0 < r.metrics.settling_time_s < 6.0


def test_measured_release_is_timed_from_the_let_go(tmp_path: Path) -> None:
    """Lifted to 4.56 deg at 1 s, held by the crane for 1 s, let go: timed from the let-go."""
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 10.0, DT)
    angle = np.radians(4.56)
    y = np.where(t < 1.0, 0.0, np.where(t < 2.0, angle, angle * _free(t - 2.0)))
    y = y + rng.normal(0.0, 1.4e-4, t.size)
    r = analyse(read_bag(_measured_bag(tmp_path / 'release', t, y)))
    assert (r.mode, r.source) == ('release', 'roll/measured')
    assert (r.drop_ns / NS - 10.0) == pytest.approx(2.0, abs=3 * DT)
    assert r.metrics.final == pytest.approx(0.0, abs=0.01)        # the level before the lift
    # e^(-0.77 t) = 0.02 at 5.08 s: the 2 % band of the release angle.
    assert r.metrics.settling_time_s == pytest.approx(5.0, abs=0.25)


# --- issue 13: incomplete and damaged records marked, unique names, bad arguments -----------

def _cut_after_drop(path: Path, after_s: float) -> Path:
    """The reference step bag, ending ``after_s`` after its drop."""
    src = read_bag(STEP)
    drop_ns = analyse(src).drop_ns
    # Log times are the recorder's clock at receipt, behind the stamps by its lag: the cut is
    # at the log time the first sample after the drop was received, plus after_s.
    first = next(m for m in src.on('sim/truth')
                 if stamp_ns(src.decode(m).header.stamp) > drop_ns)
    end = first.log_time_ns + int(after_s * NS)
    with BagWriter(path) as w:
        for m in src.messages:
            if m.log_time_ns <= end:
                info = src.topics[m.topic]
                w.write_message(m.topic, info.type_name, info.schema_text, m.data,
                                m.log_time_ns)
    return path


def _row(out: str, label: str) -> list[str]:
    rows = [line for line in out.splitlines() if line.startswith(f'| {label} |')]
    assert len(rows) == 1, out
    return [cell.strip() for cell in rows[0].strip('|').split('|')]


def test_a_record_that_ends_after_the_drop_is_marked(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    short = analyse(read_bag(_cut_after_drop(tmp_path / 'short', 0.025)))
    # What the old report gave as a normal result: a peak of a tenth of a degree or so (of
    # 4.56) and settling within the record's few hundredths of a second (issue 13).
    assert 0.0 < short.metrics.peak < 1.0
    assert short.metrics.settling_time_s is not None and short.metrics.settling_time_s <= 0.05
    assert not short.peak_measured and not short.settling_measured
    assert short.incomplete == (f'record ends {short.t_s[-1]:.2f} s after the drop: peak and '
                                'settling not measured')
    # Past the peak but not long enough after the band is entered: settling not measured.
    mid = analyse(read_bag(_cut_after_drop(tmp_path / 'mid', 5.5)))
    assert mid.peak_measured and not mid.settling_measured
    assert 'settling not measured (needs 1 s)' in mid.incomplete
    assert main([str(tmp_path / 'short'), str(tmp_path / 'mid'), str(STEP),
                 '--out', str(tmp_path / 'out')]) == 0
    out = capsys.readouterr().out
    cells = _row(out, 'short')
    assert cells[4] == cells[6] == cells[8] == 'not measured'
    assert cells[-1] == short.incomplete
    assert _row(out, 'mid')[4] == '4.560' and _row(out, 'mid')[6] == 'not measured'
    assert _row(out, 'passive_step')[-1] == 'complete'
    assert _row(out, 'passive_step')[6] == '5.00'


def test_a_damaged_record_is_marked_in_the_table(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / 'damaged'
    shutil.copytree(STEP, bag)
    t0, t1 = corrupt_chunk(next(bag.glob('*.mcap')), after_s=4.0)    # one chunk after the drop
    r = analyse(read_bag(bag))
    # The chunk's samples are lost: the gap spans it, to the samples either side.
    assert len(r.gaps) == 1 and r.gaps[0][1] == pytest.approx(t1 - t0, abs=0.02)
    assert main([str(bag), '--out', str(tmp_path / 'out')]) == 0
    record = _row(capsys.readouterr().out, 'damaged')[-1]
    assert record.startswith('damaged: 1 damaged place(s) in the bag; 1 gap(s) after the '
                             f'drop, {r.gaps[0][1]:.2f} s of roll missing')


def test_bags_of_the_same_name_get_distinct_rows_and_plots(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]
                                                           ) -> None:
    shutil.copytree(STEP, tmp_path / 'a' / 'run')
    shutil.copytree(RELEASE, tmp_path / 'b' / 'run')
    out = tmp_path / 'out'
    assert main([str(tmp_path / 'a' / 'run'), str(tmp_path / 'b' / 'run'), str(STEP), str(STEP),
                 '--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert _row(text, 'a/run')[1] == 'step' and _row(text, 'b/run')[1] == 'release'
    assert _row(text, 'passive_step')[1] == _row(text, 'passive_step (2)')[1] == 'step'
    pngs = sorted(q.name for q in out.glob('*.png'))
    assert pngs == ['a_run.png', 'b_run.png', 'passive_step.png', 'passive_step_2.png']


@pytest.mark.parametrize('window', ['1e300', 'inf', '2e6'])
def test_drop_report_huge_window_is_refused(tmp_path: Path, window: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main([str(STEP), '--window', window, '--out', str(tmp_path / 'out')])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert 'Traceback' not in err and '--window' in err.strip().splitlines()[-1]
    assert not (tmp_path / 'out').exists()
    assert main([str(STEP), '--window', '1e6', '--out', str(tmp_path / 'ok')]) == 0


def test_drop_report_out_is_a_new_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    afile = tmp_path / 'a_file'
    afile.write_text('keep me\n')
    for out, words in ((afile, 'is a file'), (afile / 'sub', 'is a file'),
                       (STEP, 'already holds results')):
        before = sorted(str(q) for q in tmp_path.rglob('*')), sorted(STEP.iterdir())
        assert main([str(STEP), '--out', str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith('his_drop_report: ') and words in err[0]
        assert (sorted(str(q) for q in tmp_path.rglob('*')), sorted(STEP.iterdir())) == before
    assert afile.read_text() == 'keep me\n'
    # The default folder, taken: the next free one beside it.
    monkeypatch.chdir(tmp_path)
    assert main([str(STEP)]) == 0
    first = (tmp_path / 'drop_report' / 'drop_report.md').read_bytes()
    assert main([str(RELEASE)]) == 0
    assert (tmp_path / 'drop_report' / 'drop_report.md').read_bytes() == first
    assert '| passive_release |' in (tmp_path / 'drop_report_2' / 'drop_report.md').read_text()


# --- issue 16: the paper's figures per controller, estimate and command plotted, gaps -------

def test_each_run_is_compared_with_the_paper_figures_of_its_controller(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bags = [REFERENCE / name for name in ('passive_step', 'moderate_step', 'aggressive_step',
                                          'passive_release')]
    assert main([*map(str, bags), '--out', str(tmp_path / 'out')]) == 0
    out = capsys.readouterr().out
    header = [c.strip() for c in next(line for line in out.splitlines()
                                      if line.startswith('| bag |')).strip('|').split('|')]
    assert header[:9] == ['bag', 'mode', 'controller', 'source', 'peak roll (deg)', 'paper',
                          '2 % settling (s)', 'paper', 'final (deg)']
    # (controller, paper peak, paper settling): the paper's section 5 per controller.
    expected = {'passive_step': ('passive', '4.56', '5'),
                'moderate_step': ('moderate', '3.0', '4'),
                'aggressive_step': ('aggressive', '2.05', '4'),
                'passive_release': ('passive', '(start angle)', '5')}
    for label, (controller, peak, settle) in expected.items():
        cells = _row(out, label)
        assert (cells[2], cells[5], cells[7]) == (controller, peak, settle), cells
    assert '4.56' not in _row(out, 'moderate_step')[5]


def test_controller_from_the_bag_context() -> None:
    from his_control.analysis.drop_report import controller_of, paper_figures
    # The recorder met the controller passive; it engaged before the drop (/parameter_events).
    assert controller_of(read_bag(REFERENCE / 'moderate_step', ['sim/truth'])) == 'passive'
    assert controller_of(read_bag(REFERENCE / 'moderate_step',
                                  ['sim/truth', '/parameter_events'])) == 'moderate'
    assert controller_of(read_bag(RELEASE, ['sim/truth'])) == 'passive'
    # A bag that holds no lqr_controller parameters (sim_rig recorded alone): unknown.
    from dataclasses import replace
    from his_control.recording.bag_writer import BagContext
    alone = replace(read_bag(RELEASE, ['sim/truth']), context=BagContext())
    assert controller_of(alone) is None
    assert paper_figures('step', 'aggressive') == ('2.05', '4')
    assert paper_figures('release', 'passive') == ('(start angle)', '5')
    assert paper_figures('step', 'custom') == ('\u2014', '\u2014')
    assert paper_figures('step', None) == ('\u2014', '\u2014')


def _line(ax: Any, label: str) -> tuple[np.ndarray, np.ndarray]:
    """The data of the one line labelled ``label`` on ``ax``."""
    lines = [ln for ln in ax.get_lines() if ln.get_label() == label]
    assert len(lines) == 1, [ln.get_label() for ln in ax.get_lines()]
    return (np.asarray(lines[0].get_xdata(), dtype=float),
            np.asarray(lines[0].get_ydata(), dtype=float))


def test_the_figure_shows_estimate_and_command_each_on_its_axis() -> None:
    from matplotlib import pyplot as plt
    from his_control.analysis.drop_report import figure
    r = analyse(read_bag(REFERENCE / 'moderate_step'))
    fig = figure(r)
    try:
        axes = fig.get_axes()
        assert [ax.get_ylabel() for ax in axes] == ['roll (deg)', 'motor speed (rad/s)',
                                                    'piston travel (mm)', 'pressure (kPa)']
        assert axes[-1].get_xlabel() == 'time from the drop (s)'
        assert all(ax.get_shared_x_axes().joined(axes[0], ax) for ax in axes)
        t, roll = _line(axes[0], 'roll (sim/truth)')
        np.testing.assert_array_equal(roll, r.roll_deg)
        est = r.extra['estimate_deg']
        t, y = _line(axes[0], 'roll estimate (roll/estimate)')
        np.testing.assert_array_equal(y, est.y)
        np.testing.assert_allclose(t, (est.t_ns - r.drop_ns) / NS)
        assert np.nanmax(y) == pytest.approx(4.0, abs=0.1), 'the estimate follows the peak'
        cmd = r.extra['command_rad_s']
        t, y = _line(axes[1], 'speed command (actuator/speed_cmd)')
        np.testing.assert_array_equal(y, cmd.y)
        assert np.max(np.abs(y)) > 50.0, 'the active controller commands tens of rad/s'
        _, speed = _line(axes[1], 'motor speed')
        assert np.max(np.abs(speed)) == pytest.approx(r.speed_rad_s)
        _, piston = _line(axes[2], 'piston from its position at the drop')
        assert np.max(np.abs(piston)) == pytest.approx(r.travel_mm), 'mm, on its own axis'
        assert {ln.get_label() for ln in axes[3].get_lines()} == {'P1', 'P2'}
        assert fig.get_suptitle() == 'moderate_step: step drop, moderate'
    finally:
        plt.close(fig)


def test_a_gap_in_the_record_stays_a_gap_in_the_plot(tmp_path: Path) -> None:
    from matplotlib import pyplot as plt
    from his_control.analysis.drop_report import figure, with_gaps
    bag = tmp_path / 'damaged'
    shutil.copytree(STEP, bag)
    corrupt_chunk(next(bag.glob('*.mcap')), after_s=4.0)
    r = analyse(read_bag(bag))
    (start, length), = r.gaps
    fig = figure(r)
    try:
        t, y = _line(fig.get_axes()[0], 'roll (sim/truth)')
        assert np.count_nonzero(np.isnan(y)) == 1, 'one break, nothing drawn across the gap'
        k = int(np.flatnonzero(np.isnan(y))[0])
        assert t[k - 1] == pytest.approx(start) and t[k + 1] == pytest.approx(start + length)
        for ax in fig.get_axes()[1:]:
            for line in ax.get_lines():
                assert np.any(np.isnan(np.asarray(line.get_ydata(), dtype=float))), \
                    line.get_label()
    finally:
        plt.close(fig)
    t, y = with_gaps(np.array([0.0, 0.1, 0.2, 0.3]), np.array([1.0, math.nan, 3.0, 4.0]))
    assert t.size == 4 and math.isnan(y[1]), 'regular samples: a NaN kept, nothing inserted'


def _pressure_bag(path: Path, t: np.ndarray, roll: np.ndarray, p1: np.ndarray) -> Path:
    """roll/measured (rad) and his/pressure/p1 (Pa) at the same stamps, 10 s + t."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    V3, FP = 'geometry_msgs/msg/Vector3Stamped', 'sensor_msgs/msg/FluidPressure'
    with BagWriter(path) as w:
        w.add_topic('/roll/measured', V3, full_schema(V3))
        w.add_topic('/his/pressure/p1', FP, full_schema(FP))
        for ti, yi, pi in zip(t, roll, p1):
            ns = int(round((10.0 + ti) * NS))
            header = ts.types['std_msgs/msg/Header'](
                stamp=ts.types['builtin_interfaces/msg/Time'](sec=ns // NS, nanosec=ns % NS),
                frame_id='roll')
            msg = ts.types[V3](header=header, vector=ts.types['geometry_msgs/msg/Vector3'](
                x=float(yi), y=0.0, z=0.0))
            w.write('/roll/measured', bytes(ts.serialize_cdr(msg, V3)), ns)
            pm = ts.types[FP](header=header, fluid_pressure=float(pi), variance=0.0)
            w.write('/his/pressure/p1', bytes(ts.serialize_cdr(pm, FP)), ns)
    return path


def test_a_missing_pressure_sample_is_not_filled(tmp_path: Path) -> None:
    """The last pressure sample NaN (as his_experiment's trace had it, filled with the
    maximum: a jump at the end): the report's peak ignores it, the plot leaves it out."""
    from matplotlib import pyplot as plt
    from his_control.analysis.drop_report import figure
    rng = np.random.default_rng(2)
    t = np.arange(0.0, 9.0, DT)
    after = np.clip(t - 1.0, 0.0, None)
    roll = np.where(t > 1.0, np.radians(2.48) * (1 - _free(after)), 0.0)
    roll = roll + rng.normal(0.0, 1.4e-4, t.size)
    p1 = 2e5 + 5e5 * roll
    p1[-1] = math.nan
    p1[t.size // 2] = math.nan
    r = analyse(read_bag(_pressure_bag(tmp_path / 'p', t, roll, p1)))
    finite = p1[np.isfinite(p1) & (t > 1.0 + DT)]
    assert r.peak_pressure_kpa == pytest.approx(float(np.max(finite)) / 1e3, rel=1e-3)
    fig = figure(r)
    try:
        _, y = _line(fig.get_axes()[3], 'P1')
        assert math.isnan(y[-1]) and np.count_nonzero(np.isnan(y)) == 2
        assert np.nanmax(y) == pytest.approx(r.peak_pressure_kpa)
    finally:
        plt.close(fig)


def test_a_controller_changed_after_the_drop_is_read_from_the_parameter_events(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """moderate_step with a recorded /parameter_events setting lqr_controller passive 3 s
    after the drop: the run ends passive (the paper's passive figures), and the record column
    says the controller changed."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    PE = 'rcl_interfaces/msg/ParameterEvent'
    src = read_bag(REFERENCE / 'moderate_step')
    drop = analyse(src).drop_ns
    value = ts.types['rcl_interfaces/msg/ParameterValue'](
        type=4, bool_value=False, integer_value=0, double_value=0.0, string_value='passive',
        byte_array_value=np.array([], dtype=np.uint8),
        bool_array_value=np.array([], dtype=np.bool_),
        integer_array_value=np.array([], dtype=np.int64),
        double_array_value=np.array([], dtype=np.float64), string_array_value=[])
    event = ts.types[PE](
        stamp=ts.types['builtin_interfaces/msg/Time'](sec=0, nanosec=0), node='/lqr_controller',
        new_parameters=[], deleted_parameters=[], changed_parameters=[
            ts.types['rcl_interfaces/msg/Parameter'](name='mode', value=value)])
    with BagWriter(tmp_path / 'switched', context=src.context) as w:
        for m in src.messages:
            info = src.topics[m.topic]
            w.write_message(m.topic, info.type_name, info.schema_text, m.data, m.log_time_ns)
        w.write_message('/parameter_events', PE, full_schema(PE),
                        bytes(ts.serialize_cdr(event, PE)), drop + 3 * NS)
    r = analyse(read_bag(tmp_path / 'switched'))
    assert r.controller == 'passive'
    assert r.controller_change == 'controller moderate at the drop, passive at the end'
    assert analyse(read_bag(tmp_path / 'switched'), window_s=2.0).controller == 'moderate'
    assert main([str(tmp_path / 'switched'), '--out', str(tmp_path / 'out')]) == 0
    cells = _row(capsys.readouterr().out, 'switched')
    assert (cells[2], cells[5], cells[7]) == ('passive', '4.56', '5')
    assert cells[-1] == 'controller moderate at the drop, passive at the end'
