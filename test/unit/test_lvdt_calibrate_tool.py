"""his_lvdt_calibrate end to end: on a simulated IIO folder whose input the test sets per
position (a scripted stdin), and from a points file; what it writes loads with the driver's
own parameter loading."""
from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

import pytest

from his_control.analysis.lvdt_calibrate import main
from his_control.core.lvdt.params import LvdtDriverParams
from his_control.core.params import from_flat, load_node_yaml
from his_control.sim.iio_device import SimIioDevice

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config' / 'lvdt_driver.yaml'
GAIN, OFFSET = 0.0123, 0.37          # the simulated sensor: z = GAIN (v - OFFSET)


class Operator(io.StringIO):
    """stdin of an operator who moves the core before answering: each line read first puts
    the next position's volts on the simulated ADC input."""

    def __init__(self, device: SimIioDevice, positions_m: list[float],
                 lines: list[str] | None = None, volts: dict[int, float] | None = None) -> None:
        super().__init__()
        self.device, self.positions, self.lines = device, positions_m, lines
        self.volts = volts or {}
        self.n = 0

    def readline(self, size: int | None = -1) -> str:   # type: ignore[override]
        if self.n == len(self.positions):
            return ''
        z = self.positions[self.n]
        self.device.set_input_volts(0, self.volts.get(self.n, z / GAIN + OFFSET))
        line = self.lines[self.n] if self.lines is not None else '\n'
        self.n += 1
        return line


@pytest.fixture
def device(tmp_path: Path) -> SimIioDevice:
    dev = SimIioDevice(tmp_path / 'sys')
    dev.add_input(0, volts=OFFSET)
    return dev


def _args(device: SimIioDevice, *more: str) -> list[str]:
    return ['--node', 'lvdt_left', '--config', str(CONFIG), '--iio-dir', str(device.dir),
            '--channel', '0', '--samples', '5', '--sample-rate-hz', '5000', *more]


def test_prompted_positions_on_the_iio_channel(device: SimIioDevice, tmp_path: Path) -> None:
    positions_mm = [0.0, 5.0, 10.0, -5.0, -10.0, 40.0, -40.0]
    out = tmp_path / 'new.yaml'
    stdout = io.StringIO()
    code = main(_args(device, '--positions', ','.join(f'{p:g}' for p in positions_mm),
                      '--output', str(out)),
                stdin=Operator(device, [p * 1e-3 for p in positions_mm]), stdout=stdout)
    text = stdout.getvalue()
    assert code == 0, text
    assert text.count('press Enter') == len(positions_mm)
    assert 'move to 10 mm, press Enter' in text and 'move to -40 mm' in text
    assert f'wrote {out}' in text and 'residual max' in text
    # The driver's own loading: the right calibration, everything else as shipped.
    p = from_flat(LvdtDriverParams, load_node_yaml(out, 'lvdt_left'))
    assert p.calibration.model == 'linear'
    # The ADC's quantum is 0.3125 mV: the fit is as good as it.
    assert p.calibration.gain_m_per_v == pytest.approx(GAIN, rel=1e-4)
    assert p.calibration.offset_v == pytest.approx(OFFSET, abs=3e-4)
    shipped = from_flat(LvdtDriverParams, load_node_yaml(CONFIG, 'lvdt_left'))
    assert p.stroke_m == shipped.stroke_m and p.iio == shipped.iio
    assert load_node_yaml(out, 'lvdt_right') == load_node_yaml(CONFIG, 'lvdt_right')
    assert '# calibrated by his_lvdt_calibrate' in out.read_text()


def test_positions_from_stdin_with_yes(device: SimIioDevice, tmp_path: Path) -> None:
    positions_m = [0.0, 0.002, 0.004, -0.002, -0.004]
    out = tmp_path / 'new.yaml'
    stdout = io.StringIO()
    lines = [f'{z * 1e3:g}\n' for z in positions_m]
    code = main(_args(device, '--yes', '--output', str(out)),
                stdin=Operator(device, positions_m, lines), stdout=stdout)
    assert code == 0, stdout.getvalue()
    assert 'press Enter' not in stdout.getvalue()
    assert 'warning: the points span 8 mm' in stdout.getvalue()     # 4 % of the stroke
    p = from_flat(LvdtDriverParams, load_node_yaml(out, 'lvdt_left'))
    assert p.calibration.gain_m_per_v == pytest.approx(GAIN, rel=2e-3)


def test_an_existing_output_is_never_overwritten(device: SimIioDevice,
                                                 tmp_path: Path) -> None:
    out = tmp_path / 'new.yaml'
    out.write_text('mine\n')
    operator = Operator(device, [0.0, 0.01, -0.01])
    code = main(_args(device, '--positions', '0,10,-10', '--output', str(out)),
                stdin=operator, stdout=io.StringIO())
    assert code == 2 and out.read_text() == 'mine\n'
    assert operator.n == 0                     # refused before anything was measured
    assert sorted(p.name for p in tmp_path.iterdir()) == ['new.yaml', 'sys']
    # --force replaces it and keeps the old one.
    code = main(_args(device, '--positions', '0,10,-10', '--output', str(out), '--force'),
                stdin=Operator(device, [0.0, 0.01, -0.01]), stdout=io.StringIO())
    assert code == 0
    backups = list(tmp_path.glob('new.yaml.*.bak'))
    assert len(backups) == 1 and backups[0].read_text() == 'mine\n'


def test_a_failing_check_writes_nothing_and_exits_1(device: SimIioDevice,
                                                    tmp_path: Path) -> None:
    out = tmp_path / 'new.yaml'
    # The 10 mm point reads like 0 mm: the points are not monotonic.
    stdout = io.StringIO()
    operator = Operator(device, [0.0, 0.005, 0.010, -0.005], volts={2: OFFSET + 0.1})
    code = main(_args(device, '--positions', '0,5,10,-5', '--output', str(out)),
                stdin=operator, stdout=stdout)
    assert code == 1 and not out.exists()
    # A residual beyond the tolerance.
    code = main(_args(device, '--positions', '0,5,10,-5', '--output', str(out)),
                stdin=Operator(device, [0.0, 0.005, 0.010, -0.005],
                               volts={1: 0.0055 / GAIN + OFFSET}), stdout=io.StringIO())
    assert code == 1 and not out.exists()
    # stdin ends before the last position: nothing written, a usage error.
    code = main(_args(device, '--positions', '0,5,10,-5,-10', '--output', str(out)),
                stdin=Operator(device, [0.0, 0.005]), stdout=io.StringIO())
    assert code == 2 and not out.exists()


def test_unreadable_channel_and_bad_arguments(device: SimIioDevice, tmp_path: Path) -> None:
    assert main(_args(device, '--positions', '0,1', '--channel', '7'),
                stdin=Operator(device, [0.0]), stdout=io.StringIO()) == 2
    assert main(_args(device, '--positions', '0,x,1'), stdin=io.StringIO(),
                stdout=io.StringIO()) == 2
    assert main(_args(device, '--positions', '0,1,2', '--order', '9'), stdin=io.StringIO(),
                stdout=io.StringIO()) == 2
    assert main(['--node', 'lvdt_middle', '--config', str(CONFIG), '--yes'],
                stdin=io.StringIO(), stdout=io.StringIO()) == 2
    with pytest.raises(SystemExit) as exc:
        main(['--node', 'lvdt_left'], stdin=io.StringIO(), stdout=io.StringIO())
    assert exc.value.code == 2            # no source of points given


def test_points_file_as_a_process(tmp_path: Path) -> None:
    """The exit codes as a shell sees them, from a file of points measured with gauge
    blocks (volts, mm)."""
    good = tmp_path / 'points.csv'
    good.write_text('volts,position_mm\n# gauge blocks\n0.37,0\n0.7765,5\n1.183,10\n'
                    '-0.0365,-5\n-0.443,-10\n')
    bad = tmp_path / 'bad.csv'
    bad.write_text('0.37,0\n0.7765,5\n0.6,10\n')
    out = tmp_path / 'new.yaml'

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, '-m', 'his_control.analysis.lvdt_calibrate',
                               '--node', 'lvdt_right', '--config', str(CONFIG), *args],
                              capture_output=True, text=True, timeout=60, cwd=ROOT)

    proc = run('--points-file', str(bad), '--output', str(out))
    assert proc.returncode == 1 and 'check failed, nothing written' in proc.stderr
    assert not out.exists()
    proc = run('--points-file', str(good), '--output', str(out))
    assert proc.returncode == 0, proc.stderr
    p = from_flat(LvdtDriverParams, load_node_yaml(out, 'lvdt_right'))
    assert p.calibration.gain_m_per_v == pytest.approx(0.005 / 0.4065, rel=1e-9)
    assert p.calibration.offset_v == pytest.approx(0.37, abs=1e-9)
    assert load_node_yaml(out, 'lvdt_left') == load_node_yaml(CONFIG, 'lvdt_left')
    before = out.read_text()
    proc = run('--points-file', str(good), '--output', str(out))
    assert proc.returncode == 2 and 'exists' in proc.stderr and out.read_text() == before
    proc = run('--points-file', str(tmp_path / 'none.csv'))
    assert proc.returncode == 2
