"""The one stamp gate (core/stamp_gate.py) and the rig's command gate built on it."""
from __future__ import annotations

import pytest

from his_control.core.command_gate import CommandGate
from his_control.core.errors import ConfigError, SampleError
from his_control.core.lti import TransferFunction
from his_control.core.model_io import load_model
from his_control.core.stamp_gate import REFUSALS, StampGate
from his_control.resources import config_path
from his_control.sim.rig import RigSimulator, SimRigParams
from his_control.core.units import NS

MS = 1_000_000


@pytest.fixture
def t0_si() -> TransferFunction:
    return load_model(config_path('models/paper_t0.yaml')).si()


def test_each_refusal_is_counted_by_reason() -> None:
    gate = StampGate(0.02, max_age_s=0.1, monotonic=True)
    now = 100 * NS
    assert gate.check(now - 5 * MS, now) == now - 5 * MS
    cases = [(0, 'unstamped'), (-3 * NS, 'unstamped'), (now + 21 * MS, 'future'),
             (now + 3600 * NS, 'future'), (now - 101 * MS, 'stale'),
             (now - 6 * MS, 'out_of_order')]
    for stamp, reason in cases:
        assert gate.reason(stamp, now) == reason
        with pytest.raises(SampleError):
            gate.check(stamp, now)
    assert gate.counts == {'unstamped': 2, 'future': 2, 'stale': 1, 'out_of_order': 1}
    assert gate.refused == 6 and gate.accepted == 1 and tuple(gate.counts) == REFUSALS
    assert gate.newest_ns == now - 5 * MS      # refusals change nothing


def test_within_the_tolerance_is_held_from_receipt() -> None:
    gate = StampGate(0.02)
    now = 5000 * NS
    assert gate.check(now + 20 * MS, now) == now          # at the tolerance: accepted
    assert gate.check(now - 7 * MS, now) == now - 7 * MS  # not monotonic, no age bound
    assert gate.check(now - 3600 * NS, now) == now - 3600 * NS
    assert gate.refused == 0 and gate.newest_ns == now + 20 * MS
    gate.clear()
    assert gate.newest_ns is None


def test_bad_settings_refused() -> None:
    with pytest.raises(ConfigError):
        StampGate(-0.01)
    with pytest.raises(ConfigError):
        StampGate(0.01, max_age_s=0.0)


def test_future_command_never_takes_over(t0_si: TransferFunction) -> None:
    """Issue 13: one command of 200 rad/s stamped 20 s ahead was held for 20 s and every
    honest command after it was refused as older; an hour ahead held it until a reset."""
    rig = RigSimulator(SimRigParams(), t0_si)
    rig.t_ns = 10 * NS
    for ahead_s in (20.0, 3600.0, 0.021):
        with pytest.raises(SampleError, match='ahead'):
            rig.offer_command(200.0, rig.t_ns + int(ahead_s * NS))
    assert rig.command_gate.counts['future'] == 3
    rig.step(1)
    assert rig.outputs().motor_command_rad_s == 0.0
    rig.offer_command(10.0, rig.t_ns)                  # the controller's command is taken
    rig.step(1)
    assert rig.outputs().motor_command_rad_s == 10.0


def test_command_within_tolerance_is_held_only_the_timeout(t0_si: TransferFunction) -> None:
    """Within the tolerance the timeout runs from receipt: never more than 0.1 s."""
    rig = RigSimulator(SimRigParams(), t0_si)
    rig.t_ns = 10 * NS
    rig.offer_command(50.0, rig.t_ns + 15 * MS)
    rig.step(101)                                  # the last step at 0.1 s: in force
    assert rig.outputs().motor_command_rad_s == 50.0
    rig.step(1)                                    # at 0.101 s after receipt: stopped
    assert rig.outputs().motor_command_rad_s == 0.0
    assert rig.command_gate.timed_out


def test_receipt_clock_ahead_of_the_stepped_time(t0_si: TransferFunction) -> None:
    """Real time: the node clock at receipt is the rig's clock when it is later than the
    stepped time (which trails it by up to a sample)."""
    rig = RigSimulator(SimRigParams(), t0_si)
    rig.t_ns = 10 * NS
    rig.offer_command(5.0, rig.t_ns + 30 * MS, receipt_ns=rig.t_ns + 25 * MS)
    with pytest.raises(SampleError, match='ahead'):
        rig.offer_command(5.0, rig.t_ns + 60 * MS, receipt_ns=rig.t_ns + 25 * MS)


def test_future_disturbance_refused(t0_si: TransferFunction) -> None:
    """Issue 13: a disturbance stamped 8 s ahead was applied for 8.5 s."""
    rig = RigSimulator(SimRigParams(), t0_si)
    rig.t_ns = 10 * NS
    with pytest.raises(SampleError, match='ahead'):
        rig.offer_disturbance(5.0, rig.t_ns + 8 * NS)
    rig.step(5)
    assert rig.outputs().disturbance_nm == 0.0
    rig.offer_disturbance(5.0, rig.t_ns + 10 * MS)
    rig.step(501)                                  # the last step at 0.5 s: applied
    assert rig.outputs().disturbance_nm == 5.0
    rig.step(1)                                    # at 0.501 s after receipt: dropped
    assert rig.outputs().disturbance_nm == 0.0
    assert rig.disturbance_gate.counts['future'] == 1


def test_command_gate_counts_non_finite_apart() -> None:
    gate = CommandGate(0.1, 0.02)
    with pytest.raises(SampleError, match='non-finite'):
        gate.offer(float('nan'), NS, NS)
    with pytest.raises(SampleError, match='ahead'):
        gate.offer(1.0, 2 * NS, NS)
    assert gate.counts == {'non_finite': 1, 'unstamped': 0, 'future': 1, 'stale': 0,
                           'out_of_order': 0}
    assert gate.rejected == 2
