"""Offline replay of the reference bags through ControlChain against what the graph recorded.

Measured on the committed bags (offline minus recorded, valid estimates, matched by stamp,
from 1 s after the first sample): passive_step roll estimate RMS 0 rad (identical), commands
both 0; moderate_step RMS 9.0e-09 rad (max 7.5e-08), command RMS 0.41 rad/s (max 4.2) of a
recorded RMS 15 rad/s; aggressive_step RMS 1.2e-07 rad (max 1.3e-06), command RMS 1.8 rad/s
(max 42, near saturation) of a recorded RMS 44 rad/s. The estimate only sees measured
signals, so it agrees to rounding; a recorded command was computed by lqr_controller from the
estimate and the piston state arriving over two topics in the graph's order (the travel limit
and the integral see the piston a sample earlier or later than offline) and from an integral
carried from before the recording, so the commands are compared within 10 % of the recorded
RMS command.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from his_control.analysis.chain_replay import TOPICS, ChainReplay, replay_chain
from his_control.analysis.drop_report import main as drop_report
from his_control.recording.bag_reader import read_bag

REFERENCE = Path(__file__).resolve().parents[2] / 'bags' / 'reference'


def _replay(name: str) -> ChainReplay:
    return replay_chain(read_bag(REFERENCE / name, TOPICS))


def _recorded_rms_command(name: str) -> float:
    bag = read_bag(REFERENCE / name, ['actuator/speed_cmd'])
    v = [bag.decode(m).velocity[0] for m in bag.on('actuator/speed_cmd')]
    return float(np.sqrt(np.mean(np.square(v))))


def test_passive_estimate_and_command_match_the_recording() -> None:
    r = _replay('passive_step')
    assert r.source.startswith('bag') and not r.damage
    assert r.estimate_valid.matched > 1400 and r.estimate.unmatched == 0
    assert r.estimate_valid.rms < 1e-9 and r.estimate_valid.max_abs < 1e-8
    assert r.command.matched > 1400 and r.command.max_abs == 0.0


@pytest.mark.parametrize('name, est_rms_rad', [('moderate_step', 1e-6),
                                               ('aggressive_step', 1e-5)])
def test_active_estimate_and_command_match_the_recording(name: str,
                                                         est_rms_rad: float) -> None:
    r = _replay(name)
    assert r.estimate_valid.matched > 1400
    assert r.estimate_valid.rms < est_rms_rad
    assert r.command.matched > 1400
    assert r.command.rms < 0.1 * _recorded_rms_command(name)


def test_damaged_bag_gives_one_line_and_a_partial_replay(tmp_path: Path) -> None:
    src = REFERENCE / 'passive_step'
    dst = tmp_path / 'passive_step'
    shutil.copytree(src, dst)
    mcap = dst / 'passive_step_0.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    r = replay_chain(read_bag(dst, TOPICS))
    assert len(r.damage) == 1 and '\n' not in r.damage[0] and 'truncated' in r.damage[0]
    whole = _replay('passive_step')
    assert 100 < len(r.t_ns) < 0.8 * len(whole.t_ns)
    assert r.estimate_valid.matched > 100 and r.estimate_valid.rms < 1e-9


def test_drop_report_prints_the_comparison(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert drop_report([str(REFERENCE / 'moderate_step'), '--replay-chain',
                        '--out', str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert 'moderate_step: chain replay:' in out and 'roll estimate vs recorded' in out
