"""The motor drive's own rules (core/drive_guard.py), with numbers: command timeout on the
node clock and on the steady clock, speed clamp, braking zone on both sides, e-stop latch and
its reset refused while the input is asserted, refused stamps, the order of the reasons."""
from __future__ import annotations

import math

import pytest

from his_control.core.controller import LqrControllerParams, travel_limited
from his_control.core.drive_guard import DriveGuard, DriveGuardParams
from his_control.core.errors import ConfigError, SampleError

MS = 1_000_000
T0 = 1_000 * 10**9          # node clock at the start (ns)
S0 = 5_000 * 10**9          # steady clock at the start (ns)
LEAD = 0.005


def guard(**kw: float) -> DriveGuard:
    values: dict[str, float] = dict(command_timeout_s=0.1, max_speed_rad_s=300.0,
                                    lead_m_per_rev=LEAD, travel_limit_m=0.04,
                                    brake_distance_m=0.005)
    values.update(kw)
    return DriveGuard(DriveGuardParams(**values))


def motor_rad(piston_m: float, centre: float = 0.0) -> float:
    return piston_m / LEAD * 2.0 * math.pi + centre


def test_defaults_are_the_rig_and_checks() -> None:
    p = DriveGuardParams()
    assert (p.max_speed_rad_s, p.lead_m_per_rev, p.travel_limit_m) == (314.0, 0.005, 0.04)
    with pytest.raises(ConfigError, match='brake_distance_m=0.05 must be smaller'):
        DriveGuardParams(brake_distance_m=0.05)
    with pytest.raises(ConfigError, match='command_timeout_s'):
        DriveGuardParams(command_timeout_s=0.0)
    assert p.piston_m(2.0 * math.pi) == pytest.approx(0.005)        # one turn, one lead
    assert DriveGuardParams(centre_motor_rad=10.0).piston_m(10.0) == 0.0


def test_a_command_is_held_for_the_timeout_then_zero() -> None:
    g = guard()
    g.offer(50.0, T0, T0, S0)
    d = g.decide(T0 + 100 * MS, S0 + 100 * MS, 0.0, enabled=True)
    assert (d.speed_rad_s, d.reason) == (50.0, 'ok')               # 0.100 s: still held
    d = g.decide(T0 + 101 * MS, S0 + 50 * MS, 0.0, enabled=True)
    assert (d.speed_rad_s, d.reason) == (0.0, 'timeout')           # 0.101 s on the node clock
    g.offer(20.0, T0 + 200 * MS, T0 + 200 * MS, S0 + 200 * MS)
    assert g.decide(T0 + 210 * MS, S0 + 210 * MS, 0.0, enabled=True).speed_rad_s == 20.0
    # The node clock stalls (sim time, no /clock): the steady clock still times it out.
    d = g.decide(T0 + 210 * MS, S0 + 301 * MS, 0.0, enabled=True)
    assert (d.speed_rad_s, d.reason) == (0.0, 'timeout')
    assert g.command_age_s(S0 + 301 * MS) == pytest.approx(0.101)


def test_no_command_ever_is_a_timeout() -> None:
    d = guard().decide(T0, S0, 0.0, enabled=True)
    assert (d.speed_rad_s, d.reason) == (0.0, 'timeout')


def test_the_timeout_runs_from_the_earlier_of_stamp_and_receipt() -> None:
    g = guard()
    g.offer(50.0, T0 - 60 * MS, T0, S0)             # stamped 60 ms before its receipt
    assert g.decide(T0 + 40 * MS, S0 + 40 * MS, 0.0, enabled=True).speed_rad_s == 50.0
    assert g.decide(T0 + 41 * MS, S0 + 41 * MS, 0.0, enabled=True).reason == 'timeout'


def test_speed_is_clamped_and_counted() -> None:
    g = guard(max_speed_rad_s=300.0)
    g.offer(-450.0, T0, T0, S0)
    d = g.decide(T0, S0, 0.0, enabled=True)
    assert (d.speed_rad_s, d.reason, d.requested_rad_s) == (-300.0, 'clamped', -450.0)
    g.offer(299.0, T0 + MS, T0 + MS, S0)
    assert g.decide(T0 + MS, S0, 0.0, enabled=True).reason == 'ok'
    assert g.clamps == 1 and g.counts['clamped'] == 1 and g.counts['ok'] == 1


@pytest.mark.parametrize('side', [1.0, -1.0])
def test_braking_zone_towards_either_end_stop(side: float) -> None:
    """Inside 5 mm of the 40 mm limit the speed towards it is at most 300 rad/s x room/5 mm;
    away from it free; at and beyond the limit zero towards it."""
    g = guard(centre_motor_rad=7.0)
    cases = [(0.030, 300.0, 300.0, 'ok'),          # outside the zone
             (0.0349, 300.0, 300.0, 'ok'),         # just outside its edge (35 mm)
             (0.0375, 300.0, 150.0, 'travel_limit'),   # halfway: 300 x 2.5/5
             (0.039, 100.0, 60.0, 'travel_limit'),     # 300 x 1/5 = 60 < 100
             (0.039, 50.0, 50.0, 'ok'),                # below the envelope: unchanged
             (0.040, 300.0, 0.0, 'travel_limit'),      # at the limit
             (0.045, 300.0, 0.0, 'travel_limit')]      # beyond it
    for i, (x, asked, allowed, reason) in enumerate(cases):
        stamp = T0 + i * MS
        g.offer(side * asked, stamp, stamp, S0)
        d = g.decide(stamp, S0, motor_rad(side * x, 7.0), enabled=True)
        assert d.speed_rad_s == pytest.approx(side * allowed), (x, asked)
        assert d.reason == reason and d.piston_m == pytest.approx(side * x)
        # Away from the limit: never limited, even beyond it.
        g.offer(-side * asked, stamp, stamp, S0)
        d = g.decide(stamp, S0, motor_rad(side * x, 7.0), enabled=True)
        assert (d.speed_rad_s, d.reason) == (-side * asked, 'ok'), x


def test_the_travel_rule_is_the_controllers() -> None:
    """One function for both: the controller's own travel limit is travel_limited."""
    p = LqrControllerParams()
    for x, u in ((0.033, 300.0), (-0.034, -200.0), (0.036, 10.0), (0.01, -300.0)):
        expected = travel_limited(u, x, p.travel_limit_m, p.brake_distance_m,
                                  p.max_speed_rad_s)
        g = guard(travel_limit_m=p.travel_limit_m, brake_distance_m=p.brake_distance_m,
                  max_speed_rad_s=p.max_speed_rad_s)
        g.offer(u, T0, T0, S0)
        assert g.decide(T0, S0, motor_rad(x), enabled=True).speed_rad_s == expected


def test_no_position_means_no_motion() -> None:
    g = guard()
    g.offer(10.0, T0, T0, S0)
    d = g.decide(T0, S0, None, enabled=True)
    assert (d.speed_rad_s, d.reason) == (0.0, 'travel_limit')


def test_estop_latches_until_reset_and_reset_is_refused_while_asserted() -> None:
    g = guard()
    g.offer(50.0, T0, T0, S0)
    g.estop_asserted(True, 'actuator/estop')
    d = g.decide(T0, S0, 0.0, enabled=True)
    assert (d.speed_rad_s, d.reason) == (0.0, 'estop')
    assert g.reset_estop() == (False, 'e-stop input still asserted: release it first')
    assert g.estop_latched
    g.estop_asserted(False, 'actuator/estop')
    g.offer(50.0, T0 + MS, T0 + MS, S0)
    assert g.decide(T0 + MS, S0, 0.0, enabled=True).reason == 'estop'   # released: latched
    ok, why = g.reset_estop()
    assert ok and why == 'e-stop reset' and not g.estop_latched
    # The command in force before the reset does not come back: a fresh one is needed.
    assert g.decide(T0 + 2 * MS, S0, 0.0, enabled=True).reason == 'timeout'
    g.offer(40.0, T0 + 3 * MS, T0 + 3 * MS, S0)
    assert g.decide(T0 + 3 * MS, S0, 0.0, enabled=True).speed_rad_s == 40.0
    # A service request latches without an asserted input: reset at once.
    g.latch_estop('~/estop')
    assert g.estop_reason == '~/estop' and g.decide(T0, S0, 0.0, enabled=True).speed_rad_s == 0
    assert g.reset_estop()[0]


def test_refused_commands_never_move_the_motor() -> None:
    g = guard(future_stamp_tolerance_s=0.02)
    for speed, stamp, reason in ((100.0, T0 + 21 * MS, 'future'),    # 21 ms ahead
                                 (100.0, 0, 'unstamped'),
                                 (100.0, T0 - 150 * MS, 'stale'),
                                 (math.nan, T0, 'non_finite')):
        with pytest.raises(SampleError):
            g.offer(speed, stamp, T0, S0)
        assert g.gate.counts[reason] == 1
        assert g.decide(T0, S0, 0.0, enabled=True).speed_rad_s == 0.0
    g.offer(100.0, T0 + 20 * MS, T0, S0)           # 20 ms ahead: within the tolerance
    assert g.decide(T0, S0, 0.0, enabled=True).speed_rad_s == 100.0
    with pytest.raises(SampleError, match='older than the one in force'):
        g.offer(5.0, T0 + 10 * MS, T0, S0)
    assert g.accepted == 1 and g.gate.rejected == 5


def test_fault_and_not_enabled_come_first() -> None:
    g = guard()
    g.offer(50.0, T0, T0, S0)
    g.latch_estop('~/estop')
    assert g.decide(T0, S0, 0.0, enabled=True, fault=True).reason == 'fault'
    assert g.decide(T0, S0, 0.0, enabled=False).reason == 'not_enabled'
    assert g.decide(T0, S0, 0.0, enabled=True).reason == 'estop'
    assert g.counts['fault'] == g.counts['not_enabled'] == g.counts['estop'] == 1


def test_new_limits_keep_the_counts_and_forget_the_command() -> None:
    g = guard()
    with pytest.raises(SampleError):
        g.offer(1.0, 0, T0, S0)
    g.offer(50.0, T0, T0, S0)
    g.set_params(DriveGuardParams(max_speed_rad_s=20.0, command_timeout_s=0.5))
    assert g.gate.counts['unstamped'] == 1 and g.gate.timeout_ns == 500 * MS
    assert g.decide(T0, S0, 0.0, enabled=True).reason == 'timeout'
    g.offer(50.0, T0 + MS, T0 + MS, S0)
    assert g.decide(T0 + MS, S0, 0.0, enabled=True).speed_rad_s == 20.0
