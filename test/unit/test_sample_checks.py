"""The shared sensor checks (core/sample_checks.py), the pressure transducers' parameters
(core/pressure.py) and the roll actuator's rules (core/roll_actuator.py), with numbers."""
from __future__ import annotations

import math

import pytest

from his_control.core.errors import ConfigError, SampleError
from his_control.core.pressure import PressureSensorsParams, fault_text, pressure_checker
from his_control.core.roll_actuator import (LoadCellParams, MomentGuard, RollActuatorParams,
                                            ramp_to_zero)
from his_control.core.sample_checks import (CheckLimits, LinearScale, SampleChecker,
                                            summary_level)
from his_control.core.units import NS

T0 = 1_000 * NS
DT = NS // 100


def limits(**kw: object) -> CheckLimits:
    base: dict[str, object] = dict(lo=0.0, hi=100.0, full_scale_v=10.0, spike_threshold=20.0,
                                   stuck_tolerance=0.01, stuck_time_s=0.05,
                                   dropout_timeout_s=0.05, recovery_samples=2)
    base.update(kw)
    return CheckLimits(**base)  # type: ignore[arg-type]


def test_linear_scale_both_ways() -> None:
    s = LinearScale(1e5, 0.5)
    assert s.to_value(2.5) == 2e5 and s.to_v(2e5) == 2.5
    with pytest.raises(ConfigError):
        LinearScale(0.0)


def test_checker_range_unreadable_recovery_and_switched_off_checks() -> None:
    chk = SampleChecker(limits(), LinearScale(10.0).to_value, T0)
    out = [chk.update(1.0 + 0.01 * i, T0 + i * DT).status for i in range(4)]
    assert out == ['withheld', 'withheld', 'ok', 'ok']
    assert chk.update(-0.1, T0 + 4 * DT).status == 'below_range'     # -1 < lo
    assert chk.update(10.5, T0 + 5 * DT).status == 'above_range'     # beyond the ADC
    assert chk.update(-10.5, T0 + 6 * DT).status == 'below_range'
    v = chk.unreadable('no such file', T0 + 7 * DT)
    assert v.status == 'unreadable' and chk.fault == 'unreadable'
    assert chk.last_problem == 'no such file'
    level, message = summary_level(chk, lambda f: f'{f} text')
    assert level == 'ERROR' and message == 'unreadable: unreadable text; not publishing'
    out = [chk.update(1.0 + 0.01 * i, T0 + (8 + i) * DT).status for i in range(3)]
    assert out == ['withheld', 'withheld', 'ok'] and chk.last_problem == ''
    assert chk.counts['below_range'] == 2 and chk.counts['above_range'] == 1
    # Spike and stuck switched off (the load cell): a held value and a step are fine.
    off = SampleChecker(limits(spike_threshold=math.inf, stuck_time_s=math.inf,
                               recovery_samples=0), LinearScale(10.0).to_value, T0)
    out = [off.update(v, T0 + i * DT).status for i, v in enumerate([1.0] * 50 + [5.0])]
    assert set(out) == {'ok'} and off.last_value == 50.0


def test_checker_refuses_fault_names_it_does_not_have() -> None:
    with pytest.raises(ConfigError):
        SampleChecker(limits(below='out_of_stroke'), LinearScale(1.0).to_value, T0)
    chk = SampleChecker(limits(below='x', above='x'), LinearScale(1.0).to_value, T0,
                        faults=('x', 'nan', 'inf', 'spike', 'stuck', 'dropout',
                                'time_backwards'))
    with pytest.raises(ConfigError):
        chk.unreadable('why', T0)


def test_pressure_params_and_checker() -> None:
    p = PressureSensorsParams()
    chk = pressure_checker(p, 'p1', T0)
    for i in range(p.recovery_samples):
        assert chk.update(2.0 + 0.001 * i, T0 + i * DT).status == 'withheld'
    v = chk.update(2.01, T0 + 10 * DT)
    assert v.ok and v.value == pytest.approx(2.01e5)
    assert chk.update(10.1, T0 + 11 * DT).status == 'above_range'      # 1.01 MPa
    assert chk.update(-0.2, T0 + 12 * DT).status == 'below_range'      # -20 kPa
    assert '1e+06 Pa' in fault_text('above_range', p)
    assert p.variance_pa2 == 1e6
    for kw, why in (({'min_pa': 1e6}, 'min_pa'), ({'stuck_tolerance_pa': 1e5}, 'spike'),
                    ({'sample_rate_hz': 5.0}, 'dropout_timeout_s')):
        with pytest.raises(ConfigError, match=why):
            PressureSensorsParams(**kw)  # type: ignore[arg-type]


def test_moment_guard_rules_in_order() -> None:
    g = MomentGuard(RollActuatorParams(command_timeout_s=0.1, max_moment_nm=50.0))
    assert g.decide(T0, 0, active=True).reason == 'timeout'
    g.offer(20.0, T0, T0, 0)
    assert g.decide(T0, 0, active=False).reason == 'inactive'
    d = g.decide(T0 + NS // 20, NS // 20, active=True)
    assert (d.moment_nm, d.reason) == (20.0, 'ok')
    assert g.decide(T0 + NS // 5, NS // 5, active=True).reason == 'timeout'    # node clock
    g.offer(80.0, T0 + NS, T0 + NS, NS)
    d = g.decide(T0 + NS, NS, active=True)
    assert (d.moment_nm, d.reason, d.requested_nm, g.clamps) == (50.0, 'clamped', 80.0, 1)
    assert g.decide(T0 + NS, NS + NS // 5, active=True).reason == 'timeout'    # steady clock
    for stamp in (T0 + 20 * NS, T0 - 10 * NS, 0):                # future, stale, unstamped
        with pytest.raises(SampleError):
            g.offer(10.0, stamp, T0 + 2 * NS, 2 * NS)
    with pytest.raises(SampleError):
        g.offer(float('nan'), T0 + 2 * NS, T0 + 2 * NS, 2 * NS)
    assert g.gate.rejected == 4 and g.gate.value == 80.0
    g.offer(10.0, T0 + 2 * NS, T0 + 2 * NS, 2 * NS)
    g.estop_asserted(True, 'topic')
    assert g.decide(T0 + 2 * NS, 2 * NS, active=True).reason == 'estop'
    assert g.reset_estop()[0] is False
    g.estop_asserted(False, 'topic')
    assert g.estop_latched and g.reset_estop() == (True, 'e-stop reset')
    assert g.decide(T0 + 2 * NS, 2 * NS, active=True).reason == 'timeout'   # forgotten
    assert g.volts(25.0) == 0.25


def test_roll_actuator_params_and_ramp() -> None:
    assert RollActuatorParams(zero_offset_v=0.5).scale().to_v(0.0) == 0.5
    with pytest.raises(ConfigError, match='DAC range'):
        RollActuatorParams(max_moment_nm=2000.0)          # 20 V
    with pytest.raises(ConfigError, match='zero_offset_v'):
        RollActuatorParams(zero_offset_v=11.0)
    with pytest.raises(ConfigError, match='range_nm'):
        LoadCellParams(range_nm=5000.0)                    # 50 V at 100 N*m/V
    assert ramp_to_zero(40.0, 0.0, 0.005) == [0.0]
    ramp = ramp_to_zero(40.0, 0.02, 0.005)
    assert ramp == pytest.approx([30.0, 20.0, 10.0, 0.0])
    assert LoadCellParams().limits().stuck_time_s == math.inf
