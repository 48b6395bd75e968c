"""core.rate.FrequencyStatus: diagnostic_updater's frequency status, on the caller's clock."""
from __future__ import annotations

import pytest

from his_control.core.errors import ConfigError
from his_control.core.rate import ERROR, OK, WARN, FrequencyStatus, RateCheckParams

S = 1_000_000_000


def _run(rates: list[int], params: RateCheckParams = RateCheckParams()) -> list[tuple[int, str]]:
    """Events per second for each second, judged at the end of each: (level, message)."""
    f = FrequencyStatus(params)
    f.check(0)
    out = []
    for i, n in enumerate(rates, 1):
        f.tick(n)
        r = f.check(i * S)
        out.append((r.level, r.message))
    return out


def test_in_band_low_high_and_silent():
    assert _run([200] * 6)[-1] == (OK, 'desired frequency met')
    assert _run([200] * 5 + [181])[-1] == (OK, 'desired frequency met')   # window mean 196
    assert _run([170] * 6)[-1] == (WARN, 'frequency too low')             # < 180
    assert _run([230] * 6)[-1] == (WARN, 'frequency too high')            # > 220
    silent = _run([0] * 6)
    assert silent[0] == (OK, 'no events yet')              # a node just started
    assert silent[-1] == (ERROR, 'no events recorded')     # a whole window without one


def test_the_window_forgets_the_past():
    # 5 s at 200 Hz, then the stream halves: too low once the window holds mostly the new
    levels = _run([200] * 5 + [100] * 5)
    assert levels[5][0] == OK and levels[-1] == (WARN, 'frequency too low')


def test_values_carry_diagnostic_updaters_keys():
    f = FrequencyStatus(RateCheckParams(min_hz=190.0, max_hz=210.0, tolerance=0.0, window=2))
    f.check(0)
    f.tick(400)
    r = f.check(2 * S)
    assert r.values['Events in window'] == '400' and r.values['Events since startup'] == '400'
    assert float(r.values['Actual frequency (Hz)']) == 200.0
    assert float(r.values['Duration of window (s)']) == 2.0
    assert r.values['Minimum acceptable frequency (Hz)'] == '190'
    assert r.values['Maximum acceptable frequency (Hz)'] == '210'
    assert 'Target frequency (Hz)' not in r.values             # a band, not a target
    assert 'Target frequency (Hz)' in FrequencyStatus(RateCheckParams()).check(S).values


def test_time_going_back_starts_the_window_again():
    f = FrequencyStatus(RateCheckParams())
    f.check(10 * S)
    f.tick(200)
    assert f.check(11 * S).level == OK
    f.tick(5)
    r = f.check(S)                     # a rig reset: the clock is back at 1 s
    assert r.message == 'no window yet' and r.level == OK
    f.tick(200)
    assert f.check(2 * S).message == 'desired frequency met'


def test_a_new_band_applies_at_once_and_a_bad_one_is_refused():
    f = FrequencyStatus(RateCheckParams())
    f.check(0)
    for i in range(1, 7):
        f.tick(100)
        r = f.check(i * S)
    assert r.message == 'frequency too low'
    f.set_params(RateCheckParams(min_hz=100.0, max_hz=100.0, window=2))
    f.tick(100)
    assert f.check(7 * S).message == 'desired frequency met'
    with pytest.raises(ConfigError, match='below min_hz'):
        RateCheckParams(min_hz=200.0, max_hz=100.0).check()
